"""dworldeval in the suites: the tokenized-oracle row beside it, and scoring a given checkpoint."""

import numpy as np
import pytest

from adapters.change_coding import dilate, upsample

from harness.errors import ConfigError
from harness.results import RunResult
from harness.runner import run_suite
from reports import build_report

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def sensitivity_run(tmp_path_factory, dworldeval_smoke, suite_dataset, smoke_profile):
    ctx, _ = dworldeval_smoke
    out = tmp_path_factory.mktemp("sens_dw")
    run_suite("sensitivity", models=["oracle", "copy-last", "dworldeval"], profile=smoke_profile,
              dataset=suite_dataset, out=out, checkpoints={"dworldeval": ctx.checkpoint_dir}, show_progress=False,
              say=lambda m: None)
    build_report(out)
    return RunResult.load(out), out


def test_tokenized_oracle_runs_beside_dworldeval_and_is_no_better_than_the_oracle(sensitivity_run):
    res, out = sensitivity_run
    assert {"oracle", "copy-last", "dworldeval", "tokenized-oracle"} <= set(res.models)
    tok, oracle = res.models["tokenized-oracle"], res.models["oracle"]
    assert tok.adapter == "tokenized-oracle" and "tokenizer" in tok.display_name
    # the oracle's own-chunk frame is exact; through the tokenizer it is not
    assert oracle.metrics["lpips_own"].value == pytest.approx(0.0, abs=1e-6)
    assert tok.metrics["lpips_own"].value > 1e-3 and tok.metrics["lpips_own"].n == oracle.metrics["lpips_own"].n
    # a reference row: the report lists it with its role and never bolds it
    md = (out / "report" / "sensitivity_main.md").read_text()
    assert "tokenized-oracle (dworldeval's image tokenizer) (the simulator through the model's own tokens)" in md
    assert "**" not in md.split("tokenized-oracle")[1].split("\n")[0]


def test_tokenized_oracle_frames_are_the_tokenizers_reconstruction_of_the_simulators(dworldeval_smoke,
                                                                                      suite_dataset):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from adapters.oracle import OracleAdapter
    from harness.data.reader import DatasetReader
    from harness.rollout import imagine
    from harness.suites.base import RolloutRequest

    ctx, _ = dworldeval_smoke
    reader = DatasetReader(suite_dataset)
    tok, residual = DWorldEvalAdapter.load(ctx).reference_models()
    assert (tok.result_key, residual.result_key) == ("tokenized-oracle", "tokenized-oracle[residual]")
    ref = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[0]
    actions = reader.load_episode(ref, views=()).actions
    req = RolloutRequest(key="t/x", ref=ref, chunks=actions[4:12].reshape(2, 4, -1), start=4)  # a[4:12] from o_4
    outs = {}
    for name, model in (("tok", tok), ("residual", residual), ("oracle", OracleAdapter())):
        (_, (o,), _), = list(imagine(model, [req], reader, reader.views, 4, 4, "metaworld"))
        outs[name] = o
        model.close()
    ep = reader.load_episode(ref)
    m = tok.model
    for v in reader.views:
        assert np.array_equal(outs["oracle"].frames[v], ep.frames[v][4:13:4])  # started at t = 4, exact
        # one frame per call, as the adapter's sessions (a batch of one here): LFQ's sign at a code boundary may
        # differ in the last float bit between batch sizes
        expected = np.concatenate([m.decode_frames(m.encode_frames(f[None]), m.resolution)
                                   for f in outs["oracle"].frames[v][1:]])
        assert np.array_equal(outs["tok"].frames[v][1:], expected)
        # decoded as changes, in a session (one frame per call) and derived from the oracle's rollout (one batch):
        # exactly the previous frame wherever no code within one cell changed, and not the plain decoding
        true, grid = outs["oracle"].frames[v], m.image.tokens_shape(m.resolution)
        (derived,) = residual.derive([outs["oracle"]])
        one_by_one = np.stack([m.encode_frames(f[None])[0] for f in true]).reshape(-1, *grid)
        for frames, codes in ((outs["residual"].frames[v], one_by_one),
                              (derived.frames[v], m.encode_frames(true).reshape(-1, *grid))):
            assert np.array_equal(frames[0], true[0])
            for k in range(1, len(true)):
                closed = ~upsample(dilate((codes[k - 1] != codes[k])[None], 1), m.image.downsample)[0]
                assert np.array_equal(frames[k][closed], frames[k - 1][closed])
        assert not np.array_equal(outs["residual"].frames[v][1:], outs["tok"].frames[v][1:])
    assert np.array_equal(outs["tok"].progress, outs["oracle"].progress)
    assert DWorldEvalAdapter.load(ctx).without_memory().reference_models() == []  # one row per checkpoint


def test_a_given_checkpoint_is_checked_by_name(dworldeval_smoke, suite_dataset, smoke_profile, tmp_path):
    ctx, _ = dworldeval_smoke
    kw = dict(profile=smoke_profile, dataset=suite_dataset, out=tmp_path, show_progress=False,
              say=lambda m: None)
    with pytest.raises(ConfigError, match="not among the models"):
        run_suite("sensitivity", models=["oracle"], checkpoints={"dworldeval": ctx.checkpoint_dir}, **kw)
    with pytest.raises(ConfigError, match="not a trainable model"):
        run_suite("sensitivity", models=["oracle"], checkpoints={"oracle": ctx.checkpoint_dir}, **kw)
    with pytest.raises(ConfigError, match="no such directory"):
        run_suite("sensitivity", models=["dworldeval"], checkpoints={"dworldeval": tmp_path / "nope"}, **kw)

"""The adapter interface: registry, base-class guards, output validation and the contract every adapter meets."""

import numpy as np
import pytest

from harness.data.reader import DatasetReader
from harness.errors import UnknownNameError
from harness.models import ADAPTERS
from harness.registry import Registry, RegistryError
from harness.rollout import imagine
from harness.suites.base import RolloutRequest, ground_truth_chunks
from harness.world_model import (AdapterOutputError, Capabilities, EpisodeContext, LoadContext, Prediction,
                                 RolloutStart, WorldModel, validate_prediction)


def test_registry_lists_builtins_lazily_and_suggests_names():
    assert {"oracle", "copy-last"} <= set(ADAPTERS.names())
    with pytest.raises(UnknownNameError, match="Did you mean: copy-last"):
        ADAPTERS.get("copy-lst")


def test_registry_checks_base_class_and_name():
    reg = Registry("thing", base_cls=WorldModel, builtins={"bad": "harness.errors:HarnessError",
                                                           "missing": "no_such_module:X",
                                                           "wrong-name": "adapters.copy_last:CopyLastAdapter"})
    with pytest.raises(RegistryError, match="not a subclass"):
        reg.get("bad")
    with pytest.raises(RegistryError, match="cannot import 'no_such_module'"):
        reg.get("missing")
    with pytest.raises(RegistryError, match="declares name 'copy-last'"):
        reg.get("wrong-name")


class _AbstractMethods:
    """The three abstract methods, so each refusal test below is about the one thing it leaves out."""

    def capabilities(self):
        return Capabilities()

    def start(self, batch):
        pass

    def step(self, actions):
        pass


def test_subclass_without_name_is_refused():
    with pytest.raises(TypeError, match="must set the class attribute `name`"):
        class NoName(_AbstractMethods, WorldModel):
            pass


def test_trainable_subclass_needs_train_and_load():
    with pytest.raises(TypeError, match="train"):
        class Half(_AbstractMethods, WorldModel):
            name = "half"
            trainable = True


def _pred(B=2, res=8, views=("corner",), **kw):
    frames = {v: np.zeros((B, res, res, 3), np.uint8) for v in views}
    return Prediction(session_ids=[f"s{i}" for i in range(B)], frames=kw.pop("frames", frames), **kw)


@pytest.mark.parametrize("bad, match", [
    (lambda: _pred(frames={"corner": np.zeros((2, 8, 8, 3), np.float32)}), r"frames\['corner'\] has dtype float32"),
    (lambda: _pred(frames={"corner": np.zeros((2, 8, 9, 3), np.uint8)}), r"shape \(2, 8, 9, 3\), expected \(2, 8, 8, 3\)"),
    (lambda: _pred(frames={"corner": np.zeros((3, 8, 8, 3), np.uint8)}), r"expected \(2, 8, 8, 3\)"),
    (lambda: _pred(frames={}), "no view 'corner'"),
    (lambda: Prediction(session_ids=["s1", "s0"], frames={"corner": np.zeros((2, 8, 8, 3), np.uint8)},
                        progress=np.zeros(2)), "do not match the batch order"),
    (lambda: _pred(progress=None), "progress is None"),
    (lambda: _pred(progress=np.array([0.5, np.nan])), "progress contains NaN"),
    (lambda: _pred(progress=np.array([0.5, 1.5])), r"outside \[0, 1\]"),
    (lambda: _pred(progress=np.zeros(3)), r"progress has shape \(3,\)"),
    (lambda: {"corner": None}, "expected harness.world_model.Prediction"),
])
def test_validation_names_adapter_field_and_expectation(bad, match):
    with pytest.raises(AdapterOutputError, match=match) as e:
        validate_prediction("toy", bad(), ["s0", "s1"], ("corner",), 8, need_progress=True)
    assert "adapter 'toy'" in str(e.value)


def _requests(reader, n=2, chunk=4, k=3):
    refs = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[:n]
    return [RolloutRequest(key=f"t/{r.episode_id}", ref=r,
                           chunks=ground_truth_chunks(reader.load_episode(r, views=()), chunk)[:k]) for r in refs]


@pytest.mark.parametrize("name", [n for n in ADAPTERS.names() if not ADAPTERS.get(n).trainable])
def test_adapter_contract(name, suite_dataset, smoke_profile):
    """Every registered (non-trainable) adapter: declared capabilities, valid batched outputs in order,
    one output per chunk, sessions replaced by a new start()."""
    reader = DatasetReader(suite_dataset)
    model = ADAPTERS.get(name).load(LoadContext(profile=smoke_profile, resolution=reader.resolution,
                                                views=reader.views))
    caps = model.capabilities()
    assert isinstance(caps, Capabilities)
    views = reader.views if caps.views is None else tuple(v for v in reader.views if v in caps.views)
    reqs = _requests(reader)
    for _ in range(2):  # a second start() replaces the first sessions
        (batch, outputs, episodes), = list(imagine(model, reqs, reader, views, 4, 8, "metaworld"))
        for r, o in zip(batch, outputs):
            for v in views:
                assert o.frames[v].shape == (r.n_chunks + 1, reader.resolution, reader.resolution, 3)
                assert np.array_equal(o.frames[v][0], episodes[r.ref.episode_id].frames[v][0])
            assert (o.progress is not None) == caps.progress
    getattr(model, "close", lambda: None)()


def test_oracle_reproduces_dataset_frames(suite_dataset, smoke_profile):
    from adapters.oracle import OracleAdapter

    reader = DatasetReader(suite_dataset)
    reqs = _requests(reader, n=2, k=5)
    model = OracleAdapter()
    (batch, outputs, episodes), = list(imagine(model, reqs, reader, reader.views, 4, 8, "metaworld"))
    for r, o in zip(batch, outputs):
        ep = episodes[r.ref.episode_id]
        for v in reader.views:
            assert np.array_equal(o.frames[v], ep.frames[v][:r.n_chunks * 4 + 1:4])
        assert np.allclose(o.progress, ep.progress[4:r.n_chunks * 4 + 1:4])
    model.close()


def test_privileged_context_only_for_privileged_adapters(suite_dataset):
    reader = DatasetReader(suite_dataset)
    seen = []

    class Spy(WorldModel):
        name = "spy"

        def capabilities(self):
            return Capabilities()

        def start(self, batch: RolloutStart):
            seen.append(batch.context)
            self.b = batch

        def step(self, actions):
            return Prediction(self.b.session_ids, {v: x for v, x in self.b.frames.items()})

    list(imagine(Spy(), _requests(reader), reader, reader.views, 4, 8, "metaworld"))
    assert seen == [[]]
    assert EpisodeContext("e", "metaworld", "reach-v3", 0).task == "reach-v3"


def test_sessions_start_from_every_view_the_model_supports(suite_dataset):
    """A suite scoring only the third-person view still gives a multi-view model all its views at start."""
    reader = DatasetReader(suite_dataset)
    seen = []

    class TwoViews(WorldModel):
        name = "two-views-test"

        def capabilities(self):
            return Capabilities(views=("corner", "gripperPOV"))

        def start(self, batch):
            seen.append(sorted(batch.frames))
            self.b = batch

        def step(self, actions):
            return Prediction(self.b.session_ids, dict(self.b.frames))

    (_, outputs, _), = list(imagine(TwoViews(), _requests(reader), reader, ("corner",), 4, 8, "metaworld"))
    assert seen == [["corner", "gripperPOV"]]
    assert set(outputs[0].frames) == {"corner"}

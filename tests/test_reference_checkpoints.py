"""Reference checkpoints shipped in the repository: shipped with hashes, installed only for their dataset."""

import json

import numpy as np
import pytest

from harness import reference_checkpoints as rc
from harness.errors import CheckpointError
from harness.training import COMPLETE, is_trained


@pytest.fixture
def shipped(dworldeval_smoke, tmp_path, monkeypatch):
    ctx, _ = dworldeval_smoke
    monkeypatch.setattr(rc, "reference_root", lambda: tmp_path / "reference_checkpoints")
    from harness.data.reader import DatasetReader

    d = rc.ship(ctx.checkpoint_dir, "dworldeval", "smoke", DatasetReader(ctx.dataset_dir),
                {"command": "harness train --model dworldeval --profile smoke", "minutes": 1.0, "machine": "test"})
    return ctx, d


def test_shipping_keeps_inference_files_with_their_hashes(shipped):
    ctx, d = shipped
    prov = rc.verify(d, ctx.recipe_hash)
    names = set(prov["files"])
    assert "transformer.safetensors" in names and "image_tokenizer/image_tokenizer.safetensors" in names
    assert not [n for n in names if "optim" in n or n.endswith(".npz") or n == COMPLETE]
    assert all(rc.sha256(d / n) == h for n, h in prov["files"].items())
    assert prov["command"].startswith("harness train") and prov["recipe_hash"] == ctx.recipe_hash


def test_installed_checkpoint_loads_and_predicts_as_the_original(shipped, tmp_path, suite_dataset):
    from adapters.dworldeval.adapter import DWorldEvalAdapter
    from harness.data.reader import DatasetReader
    from harness.rollout import imagine
    from harness.suites.base import RolloutRequest, ground_truth_chunks

    ctx, _ = shipped
    dest = tmp_path / "cache_ckpt"
    said = []
    assert rc.use_shipped("dworldeval", "smoke", ctx.recipe_hash, dest, said.append)
    assert is_trained(dest) and "shipped reference checkpoint" in said[0] and ctx.recipe_hash in said[0]
    assert "shipped reference checkpoint" in json.loads((dest / COMPLETE).read_text())["source"]
    reader = DatasetReader(suite_dataset)
    ref = sorted(reader.episodes(split="test"), key=lambda r: r.episode_id)[0]
    req = RolloutRequest(key="t/x", ref=ref, chunks=ground_truth_chunks(reader.load_episode(ref, views=()), 4)[:2])
    outs = []
    for where in (ctx.checkpoint_dir, dest):
        import dataclasses

        model = DWorldEvalAdapter.load(dataclasses.replace(ctx, checkpoint_dir=where))
        (_, (o,), _), = list(imagine(model, [req], reader, reader.views, 4, 4, "metaworld"))
        outs.append(o)
    for v in reader.views:
        assert np.array_equal(outs[0].frames[v], outs[1].frames[v])


def test_a_shipped_checkpoint_of_another_dataset_is_refused_by_name(shipped, tmp_path):
    ctx, d = shipped
    with pytest.raises(CheckpointError, match=f"trained on a dataset of recipe {ctx.recipe_hash}, not of this run's "
                                              "recipe 0123456789abcdef"):
        rc.verify(d, "0123456789abcdef")
    said = []
    assert not rc.use_shipped("dworldeval", "smoke", "0123456789abcdef", tmp_path / "other", said.append)
    assert "not used" in said[0] and ctx.recipe_hash in said[0] and not (tmp_path / "other").exists()


def test_an_altered_or_foreign_file_is_refused(shipped):
    ctx, d = shipped
    w = d / "transformer.safetensors"
    data = w.read_bytes()
    w.write_bytes(data[:-8] + b"\0" * 8)
    with pytest.raises(CheckpointError, match="transformer.safetensors: sha256"):
        rc.verify(d, ctx.recipe_hash)
    w.write_bytes(data)
    (d / "extra.bin").write_bytes(b"x")
    with pytest.raises(CheckpointError, match="files not in provenance.json: extra.bin"):
        rc.verify(d)


def test_the_shipped_quick_dworldeval_checkpoint_verifies_loads_and_is_the_quick_recipe():
    """The checkpoint the repository ships for the README's main command: every hash, its size, its
    provenance, and its config is the quick profile's (a changed recipe must ship a new checkpoint)."""
    import dataclasses

    from adapters.dworldeval.model import DWorldEvalModel
    from adapters.dworldeval.train import RESUMABLE_KEYS
    from harness.config import load_profile

    (shipped,) = rc.shipped_for("dworldeval", "quick")
    prov = rc.verify(shipped)
    recipe_hash = shipped.name.split("-", 1)[1]
    assert prov["recipe_hash"] == recipe_hash and prov["bytes"] <= 20e6
    assert prov["command"] == "harness train --model dworldeval --profile quick"
    assert prov["git_hash"] and prov["minutes"] > 0 and prov["machine"]
    model = DWorldEvalModel.load(shipped)
    quick = load_profile("quick").model_config("dworldeval")
    differs = {f.name for f in dataclasses.fields(quick) if getattr(quick, f.name) != getattr(model.cfg, f.name)}
    assert differs <= RESUMABLE_KEYS, differs
    with pytest.raises(CheckpointError, match=f"trained on a dataset of recipe {recipe_hash}, not of this run's"):
        rc.verify(shipped, "0" * 16)


@pytest.mark.parametrize("name", ["worldgym", "ctrlworld", "worldeval"])
def test_the_shipped_quick_baseline_checkpoints_verify_load_and_are_the_quick_recipe(name):
    """The three video-diffusion baselines' shipped checkpoints: every hash, size, provenance, one shared VAE,
    and a config that is the quick profile's (a changed recipe must ship new checkpoints)."""
    import dataclasses

    from adapters.latent_diffusion.config import RESUMABLE_KEYS
    from adapters.latent_diffusion.model import LatentVideoModel
    from harness.config import load_profile
    from harness.models import ADAPTERS

    (shipped,) = rc.shipped_for(name, "quick")
    prov = rc.verify(shipped)
    assert prov["recipe_hash"] == shipped.name.split("-", 1)[1] and prov["bytes"] <= 12e6
    assert prov["command"] == f"harness train --model {name} --profile quick"
    quick = load_profile("quick").model_config(name)
    # within the quick profile's wall-clock caps: its denoiser's and a third of the shared VAE's (a baseline
    # bounded by updates, as ctrlworld, may take up to its cap on a shared machine)
    cap_minutes = (quick.seconds + quick.vae_seconds / 3) / 60 + 1
    assert prov["git_hash"] and 0 < prov["minutes"] <= cap_minutes and prov["machine"]
    cls = ADAPTERS.get(name)
    model = LatentVideoModel.load(shipped, cls.config_class, cls.design)
    differs = {f.name for f in dataclasses.fields(quick) if getattr(quick, f.name) != getattr(model.cfg, f.name)}
    assert differs <= RESUMABLE_KEYS, differs
    vae = {rc.sha256(d / "vae" / "vae.safetensors") for d in (rc.shipped_for(n, "quick")[0]
                                                              for n in ("worldgym", "ctrlworld", "worldeval"))}
    assert len(vae) == 1  # one VAE for the three


def test_the_shipped_quick_success_judge_verifies_and_loads():
    from harness.judges.classifier import FrameSuccessClassifier

    from harness.config import load_profile
    from harness.judges.classifier import judge_model_key

    key = judge_model_key(load_profile("quick").judge)  # the quick profile's judge is the shipped one
    (shipped,) = rc.shipped_for(key, "quick")
    prov = rc.verify(shipped)
    assert prov["command"] == "harness judge --profile quick" and prov["git_hash"] and prov["minutes"] > 0
    judge = FrameSuccessClassifier.load(shipped)
    assert judge.name == "classifier (corner; policy rollouts)"


def test_every_shipped_quick_checkpoint_is_of_the_quick_recipe_with_its_dataset_record():
    """Shipped checkpoints are matched by recipe (the same on every machine), so their folder names must be the
    quick profile's recipe hash as this code computes it; the content record of the dataset they were trained on
    is shipped beside them and its content hash is the one each provenance names."""
    from harness.config import data_config_for, load_profile
    from harness.data.identity import content_hash

    recipe = data_config_for(load_profile("quick")).recipe_hash()
    records = rc.dataset_records("quick", recipe)
    for content, record in records.items():
        assert len(record["episodes"]) == 300 and content_hash(record["episodes"]) == content
    used = set()
    for model in ("dworldeval", "worldgym", "ctrlworld", "worldeval", "success-judge-with-policies"):
        (shipped,) = rc.shipped_for(model, "quick")
        prov = rc.verify(shipped, recipe)
        assert prov["dataset_content_hash"] in records, model
        assert rc.reference_root() / prov["dataset_record"] == \
            rc.dataset_record_path("quick", recipe, prov["dataset_content_hash"])
        used.add(prov["dataset_content_hash"])
    assert used == set(records)  # no record that no shipped checkpoint was trained on


def test_content_check_names_the_groups_that_differ(suite_dataset, tmp_path, monkeypatch):
    """A dataset compared with the shipped record of its recipe: identical, then with one episode's proprio and
    another's frames digests altered in the record, named group by group and episode by episode."""
    from harness.data.reader import DatasetReader

    monkeypatch.setattr(rc, "reference_root", lambda: tmp_path / "reference_checkpoints")
    reader = DatasetReader(suite_dataset)
    assert rc.content_check(reader, "smoke") is None  # nothing shipped for this recipe
    path = rc.write_dataset_record(reader, "smoke")
    same = rc.content_check(reader, "smoke")
    assert same["identical"] and "identical to the shipping machine's dataset" in same["summary"]
    assert same["shipped_content_hashes"] == [reader.content_hash]
    record = json.loads(path.read_text())
    first, second = sorted(record["episodes"])[:2]
    record["episodes"][first]["proprio"] = "0" * 16
    path.write_text(json.dumps(record))
    proprio_only = rc.content_check(reader, "smoke")
    one = proprio_only["records"][reader.content_hash]
    assert not proprio_only["identical"] and one["identical_for_metrics"]
    assert one["groups"]["proprio"]["examples"] == [first]
    assert f"proprio in 1/{len(record['episodes'])} episodes" in proprio_only["summary"]
    assert "what the metrics read (frames, actions, success, progress) is identical" in proprio_only["summary"]
    record["episodes"][second]["frames"] = "0" * 16
    path.write_text(json.dumps(record))
    frames = rc.content_check(reader, "smoke")
    assert not frames["records"][reader.content_hash]["identical_for_metrics"]
    assert "WHAT THE METRICS READ DIFFERS" in frames["summary"]


def test_content_check_compares_with_every_record_and_names_the_models_trained_on_each(suite_dataset, tmp_path,
                                                                                      monkeypatch):
    """Checkpoints of one recipe shipped from two machines' datasets: one record each, every provenance naming its
    own, and the run's sentence names which models were trained on which."""
    from harness.data.reader import DatasetReader

    monkeypatch.setattr(rc, "reference_root", lambda: tmp_path / "reference_checkpoints")
    reader = DatasetReader(suite_dataset)
    ours = rc.write_dataset_record(reader, "smoke")
    other = json.loads(ours.read_text())
    first = sorted(other["episodes"])[0]
    other["episodes"][first]["first_frame"] = "0" * 16
    other["content_hash"] = "f" * 16
    rc.dataset_record_path("smoke", reader.recipe_hash, "f" * 16).write_text(json.dumps(other))
    for model, content in (("m-here", reader.content_hash), ("m-there", "f" * 16)):
        d = rc.reference_dir(model, "smoke", reader.recipe_hash)
        d.mkdir(parents=True)
        (d / rc.PROVENANCE).write_text(json.dumps({"model": model, "recipe_hash": reader.recipe_hash,
                                                   "dataset_content_hash": content, "files": {}}))
    check = rc.content_check(reader, "smoke")
    assert check["shipped_content_hashes"] == sorted([reader.content_hash, "f" * 16]) and check["identical"]
    assert check["records"]["f" * 16]["models"] == ["m-there"] and not check["records"]["f" * 16]["identical"]
    assert f"{reader.content_hash} (m-here)" in check["summary"] and "ffffffffffffffff (m-there)" in check["summary"]


def test_a_run_generates_only_the_test_split_when_nothing_must_be_trained(tmp_path, monkeypatch):
    """The main job on a fresh machine: every learned model and the judge are shipped for the quick recipe, so
    only the test split (the one the suites read) is generated; naming a model that has no checkpoint anywhere
    (smoke ships none) makes the run train it, which needs every split."""
    from harness.config import load_profile
    from harness.runner import splits_to_generate
    from harness.suites import SUITES

    monkeypatch.setenv("HARNESS_CACHE", str(tmp_path))  # an empty cache: only what the repository ships
    controllability = SUITES.get("controllability")()
    quick, smoke = load_profile("quick"), load_profile("smoke")
    assert splits_to_generate(controllability, None, quick, None, None) == ("test",)
    assert splits_to_generate(controllability, ["dworldeval", "oracle"], quick, None, None) == ("test",)
    assert splits_to_generate(controllability, ["dworldeval"], smoke, None, None) is None
    # a suite that may need the success judge, which is trained when missing (smoke ships none): every split
    assert splits_to_generate(controllability, ["oracle"], smoke, None, None) is None
    assert splits_to_generate(SUITES.get("sensitivity")(), ["oracle"], smoke, None, None) == ("test",)

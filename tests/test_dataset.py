"""Datasets: plan and splits, write -> read round trip, checksums, corruption, resume, windows."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from harness.config import load_profile
from harness.data import layout
from harness.data.episode import record_episode
from harness.data.generate import generate_dataset
from harness.data.plan import plan_episodes
from harness.data.reader import DatasetReader
from harness.data.torch_dataset import WindowDataset
from harness.errors import ConfigError, DatasetError, UnknownNameError
from harness.policies import make_policy


def test_plan_is_deterministic_and_test_split_holds_both_groups():
    cfg = load_profile("quick").data
    plans = plan_episodes(cfg)
    assert plans == plan_episodes(cfg)
    assert len(plans) == len(cfg.tasks) * cfg.episodes_per_task
    for task in cfg.tasks:
        test = [p for p in plans if p.task == task and p.split == "test"]
        assert any(p.policy == "expert" for p in test) and any(p.policy != "expert" for p in test)
        fails = [p for p in plans if p.task == task and p.policy != "expert"]
        assert len(fails) == round(cfg.episodes_per_task * cfg.failure_share)
    seeds = [(p.task, p.seed) for p in plans]
    assert len(set(seeds)) == len(seeds)


def test_round_trip_equals_the_recorded_episodes(smoke_dataset, smoke_cfg):
    root, manifest = smoke_dataset
    reader = DatasetReader(root)
    assert len(reader.episodes()) == manifest["episodes"] == smoke_cfg.episodes_per_task
    from harness.envs import make_env

    with make_env("metaworld", resolution=smoke_cfg.resolution, views=smoke_cfg.views) as env:
        for ref in reader.episodes():
            ep = reader.load_episode(ref)
            rec = record_episode(env, make_policy(ref.policy, env), ref.task, ref.seed, smoke_cfg.views,
                                 env.task_spec(ref.task).max_steps, smoke_cfg.success_hold)
            for v in smoke_cfg.views:
                assert np.array_equal(ep.frames[v], rec.frames[v]), "frames are lossless"
            for name in ("actions", "states", "proprio", "progress", "sim_success"):
                assert np.array_equal(getattr(ep, name), getattr(rec, name)), name
            assert ref.success == rec.success


def test_manifest_splits_and_verdicts(smoke_dataset):
    root, m = smoke_dataset
    reader = DatasetReader(root)
    assert {r.episode_id for r in reader.test_success()} | {r.episode_id for r in reader.test_failure()} == \
        set(m["splits"]["test"])
    assert all(r.success for r in reader.test_success()) and not any(r.success for r in reader.test_failure())
    assert reader.test_success() and reader.test_failure(), "smoke test split has D_succ and D_fail"
    assert m["versions"]["mujoco"] and m["config"]["resolution"] == 32
    with pytest.raises(UnknownNameError):
        reader.episodes(split="tset")


def test_windows_and_torch_dataset(smoke_dataset):
    root, _ = smoke_dataset
    reader = DatasetReader(root)
    ref = reader.episodes()[0]
    ep = reader.load_episode(ref)
    w = reader.window(ref, t=5, chunk=4, history=4, stride=2)
    assert list(w.history_frame_index) == [0, 0, 1, 3]
    assert np.array_equal(w.history["corner"][3], ep.frames["corner"][3])
    assert np.array_equal(w.current["gripperPOV"], ep.frames["gripperPOV"][5])
    assert np.array_equal(w.target["corner"], ep.frames["corner"][9])
    assert np.array_equal(w.actions, ep.actions[5:9]) and w.target_progress == ep.progress[9]
    with pytest.raises(IndexError):
        reader.window(ref, t=ref.length - 2, chunk=4)
    ds = WindowDataset(reader, "train", chunk=4, history=2, stride=3)
    assert len(ds) == sum(r.length - 3 for r in reader.episodes(split="train"))
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3, shuffle=True, num_workers=0)))
    assert batch["current/corner"].shape == (3, 3, 32, 32) and batch["current/corner"].dtype == torch.uint8
    assert batch["history/corner"].shape == (3, 2, 3, 32, 32) and batch["actions"].shape == (3, 4, 4)


def _copy(root, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(root, dst)
    return dst


def test_corruption_is_detected(smoke_dataset, tmp_path):
    dst = _copy(smoke_dataset[0], tmp_path)
    shard = dst / json.loads((dst / layout.MANIFEST).read_text())["shards"][0]["file"]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=f"{shard.name}: sha256"):
        DatasetReader(dst)
    shard.write_bytes(bytes(data[:-100]))
    with pytest.raises(DatasetError, match=f"{shard.name}: .*truncated"):
        DatasetReader(dst)
    shard.unlink()
    with pytest.raises(DatasetError, match=f"{shard.name}: shard file .* missing"):
        DatasetReader(dst)
    (dst / layout.MANIFEST).write_text("{not json")
    with pytest.raises(DatasetError, match="manifest.json: not valid JSON"):
        DatasetReader(dst)
    (dst / layout.MANIFEST).unlink()
    with pytest.raises(DatasetError, match="missing dataset manifest .*resume"):
        DatasetReader(dst)


def test_missing_field_and_view_are_named(smoke_dataset, tmp_path):
    import h5py

    dst = _copy(smoke_dataset[0], tmp_path)
    reader = DatasetReader(dst)
    ref = reader.episodes()[0]
    with pytest.raises(DatasetError, match="no view 'topview'"):
        reader.load_episode(ref, views=["topview"])
    reader.close()
    with h5py.File(dst / ref.shard, "a") as f:
        del f[f"data/demo_{ref.index}/progress"]
    reader = DatasetReader(dst, verify=False)
    with pytest.raises(DatasetError, match="missing field 'progress'"):
        reader.load_episode(ref)


def test_interrupted_generation_resumes(smoke_dataset, smoke_cfg, tmp_path):
    root, manifest = smoke_dataset
    dst = _copy(root, tmp_path)
    (dst / layout.MANIFEST).unlink()  # as if killed before the end
    victim = manifest["shards"][-1]["file"]
    (dst / victim).unlink()
    (dst / victim).with_suffix(".hdf5.partial").write_bytes(b"half-written")
    kept = {s["file"]: (dst / s["file"]).stat().st_mtime_ns for s in manifest["shards"][:-1]}
    m2 = generate_dataset(smoke_cfg, dst, show_progress=False)
    assert m2["resumed_shards"] == len(manifest["shards"]) - 1
    assert all((dst / f).stat().st_mtime_ns == t for f, t in kept.items()), "finished shards are not rewritten"
    assert m2["content_hash"] == manifest["content_hash"], "resumed dataset equals the uninterrupted one"
    assert m2["recipe_hash"] == manifest["recipe_hash"]
    # a corrupt finished shard is regenerated, not trusted
    (dst / victim).write_bytes(b"garbage")
    m3 = generate_dataset(smoke_cfg, dst, show_progress=False)
    assert m3["resumed_shards"] == len(manifest["shards"]) - 1 and m3["content_hash"] == manifest["content_hash"]
    with pytest.raises(ConfigError, match="different recipe"):
        generate_dataset(dataclasses.replace(smoke_cfg, seed=99), dst, show_progress=False)


def test_failure_policies_rotate_across_tasks_balanced_and_test_share_applies():
    cfg = dataclasses.replace(load_profile("quick").data, tasks=tuple(f"t{i}" for i in range(4)),
                              episodes_per_task=10, failure_share=0.5, test_fraction=0.25, failure_test_fraction=0.6)
    plans = plan_episodes(cfg)
    counts = {p: sum(x.policy == p for x in plans) for p in cfg.failure_policies}
    # 20 suboptimal episodes over 7 policies: each appears, none more than once above another (plan version 2;
    # restarting the rotation at each task would give 5 policies 4 episodes and 2 policies none)
    assert min(counts.values()) >= 2 and max(counts.values()) - min(counts.values()) <= 1, counts
    for task in cfg.tasks:
        mine = [x for x in plans if x.task == task]
        fail_test = [x for x in mine if x.policy != "expert" and x.split == "test"]
        expert_test = [x for x in mine if x.policy == "expert" and x.split == "test"]
        assert len(fail_test) == round(5 * 0.6) and len(expert_test) == round(5 * 0.25)
    with pytest.raises(ConfigError, match="failure_test_fraction must be in"):
        dataclasses.replace(cfg, failure_test_fraction=1.0)


def test_every_listed_failure_policy_appears_on_every_platform_dataset():
    """Each profile's dataset on each platform (its [platforms.*] tables) holds every listed failure policy."""
    from harness.config import data_config_for
    from harness.errors import PlatformUnavailable

    for name in ("smoke", "quick", "paper"):
        prof = load_profile(name)
        for dataset in (prof.data.env, *prof.platforms):
            try:
                cfg = data_config_for(prof, env=dataset)
            except PlatformUnavailable:  # its tests skip with the enabling command; CI installs every platform
                continue
            used = {p.policy for p in plan_episodes(cfg)}
            assert set(cfg.failure_policies) <= used, (name, dataset, set(cfg.failure_policies) - used)


def test_plan_and_format_versions_are_part_of_the_recipe_hash(monkeypatch):
    from harness.data import layout, plan

    cfg = load_profile("smoke").data
    before = cfg.recipe_hash()
    assert dataclasses.replace(cfg, workers=cfg.workers + 1).recipe_hash() == before  # how, not what
    monkeypatch.setattr(plan, "PLAN_VERSION", plan.PLAN_VERSION + 1)
    assert cfg.recipe_hash() != before
    monkeypatch.undo()
    monkeypatch.setattr(layout, "FORMAT_VERSION", layout.FORMAT_VERSION + 1)
    assert cfg.recipe_hash() != before


def test_content_digests_come_from_the_arrays(smoke_dataset):
    """Every episode's manifest record carries a digest of each array group, equal to one recomputed from the
    arrays read back, and the content hash digests them (not the files' bytes)."""
    from harness.data.identity import ARRAY_GROUPS, content_hash, episode_digests

    root, manifest = smoke_dataset
    reader = DatasetReader(root)
    digests = reader.episode_digests()
    assert content_hash(digests) == manifest["content_hash"] == reader.content_hash
    for ref in reader.episodes()[:3]:
        ep = reader.load_episode(ref)
        again = episode_digests(ep)
        assert again == digests[ref.episode_id] and set(again) == set(ARRAY_GROUPS)
    reader.close()


def test_a_manifest_of_an_older_harness_is_refused_with_the_command(smoke_dataset, tmp_path):
    root, manifest = smoke_dataset
    dst = _copy(root, tmp_path)
    old = {k: v for k, v in manifest.items() if k not in ("recipe_hash", "content_hash")}
    (dst / layout.MANIFEST).write_text(json.dumps({**old, "dataset_hash": "63f60727a382c1d1"}))
    with pytest.raises(DatasetError, match="made by an older harness.*--overwrite"):
        DatasetReader(dst)


def test_parallel_generation_equals_serial(smoke_dataset, smoke_cfg, tmp_path):
    m = generate_dataset(dataclasses.replace(smoke_cfg, workers=2), tmp_path / "par", show_progress=False)
    assert m["recipe_hash"] == smoke_dataset[1]["recipe_hash"]
    assert m["content_hash"] == smoke_dataset[1]["content_hash"]


def test_bad_config_values_are_named():
    cfg = load_profile("smoke").data
    with pytest.raises(ConfigError, match="failure_share must be in"):
        dataclasses.replace(cfg, failure_share=1.5)
    with pytest.raises(ConfigError, match="Unknown policy spec 'nosie-1'"):
        dataclasses.replace(cfg, failure_policies=("nosie-1",))
    with pytest.raises(UnknownNameError, match="Did you mean: reach-v3"):
        generate_dataset(dataclasses.replace(cfg, tasks=("reach-v2",)), "/nonexistent/never", show_progress=False)


def test_only_the_splits_asked_for_are_generated_and_the_rest_is_added_later(smoke_dataset, smoke_cfg, tmp_path):
    """A run that reads only the test split generates only its shards; a later call for every split keeps them,
    adds the others, and ends with the same content as a dataset generated whole."""
    root, full = smoke_dataset
    out = tmp_path / "test-only"
    m = generate_dataset(smoke_cfg, out, show_progress=False, splits=("test",))
    # complete: the test split, and any split the plan leaves empty (smoke has no val episodes)
    assert m["splits_generated"] == [s for s in layout.SPLITS if s == "test" or not full["splits"][s]]
    assert not m["splits"]["train"] and not m["splits"]["val"] and full["splits"]["train"]
    assert m["splits"]["test"] == full["splits"]["test"] and m["test_failure"] == full["test_failure"]
    reader = DatasetReader(out)
    assert reader.content_hash_of("test") == DatasetReader(root).content_hash_of("test")
    assert "train" not in reader.splits_generated and not reader.episodes(split="train")
    kept = {s["file"]: (out / s["file"]).stat().st_mtime_ns for s in m["shards"]}
    assert all(f.endswith("_test.hdf5") for f in kept)
    reader.close()
    m2 = generate_dataset(smoke_cfg, out, show_progress=False)
    assert m2["splits_generated"] == list(layout.SPLITS) and m2["resumed_shards"] == len(kept)
    assert all((out / f).stat().st_mtime_ns == t for f, t in kept.items()), "test shards are not rewritten"
    assert m2["content_hash"] == full["content_hash"] and m2["recipe_hash"] == full["recipe_hash"]
    with pytest.raises(ConfigError, match="split 'dev': expected one of train, val, test"):
        generate_dataset(smoke_cfg, out, show_progress=False, splits=("dev",))

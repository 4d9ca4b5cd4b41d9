"""The oracle's rollouts are cached across runs: a second run directory reads them back without simulating,
with the same results; another request (other actions) misses the cache."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _records(run):
    return [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]


def test_a_second_run_reads_the_oracles_rollouts_back(suite_dataset, smoke_profile, tmp_path, monkeypatch):
    from adapters.oracle.adapter import OracleAdapter
    from harness import rollout_cache
    from harness.runner import run_suite

    kw = dict(models=["oracle", "copy-last"], profile=smoke_profile, dataset=suite_dataset,
              show_progress=False, say=lambda *_: None)
    first = run_suite("controllability", out=tmp_path / "first", **kw)
    assert list(rollout_cache.cache_dir("oracle").rglob("*.npz"))

    def no_simulator(self, actions):
        raise AssertionError("the simulator ran although every rollout was cached")

    monkeypatch.setattr(OracleAdapter, "step", no_simulator)
    second = run_suite("controllability", out=tmp_path / "second", **kw)
    strip = {"job", "seconds"}
    a = [{k: v for k, v in r.items() if k not in strip} for r in _records(first)]
    b = [{k: v for k, v in r.items() if k not in strip} for r in _records(second)]
    assert a == b and len(a) > 0
    # another request: its own key, so the simulator is asked (and the patched one refuses)
    from harness.data.reader import DatasetReader
    from harness.rollout import imagine
    from harness.suites.base import RolloutRequest, ground_truth_chunks

    reader = DatasetReader(suite_dataset)
    ref = reader.episodes(split="test")[0]
    chunks = ground_truth_chunks(reader.load_episode(ref, views=()), smoke_profile.eval.chunk)[:2]
    other = RolloutRequest(key="other", ref=ref, chunks=(chunks * 0.5).astype(np.float32))
    with pytest.raises(AssertionError, match="the simulator ran"):
        next(imagine(OracleAdapter(), [other], reader, tuple(reader.views), smoke_profile.eval.chunk, 4,
                     reader.config["env"]))

"""Ground truth that does not depend on the machine: quick Meta-World episodes regenerated under two OpenBLAS
kernel choices (a stand-in for two CPUs) equal, array by array, the dataset the shipped checkpoints were trained on.

The record (``adapters/reference_checkpoints/datasets/quick-<recipe>.json``) holds every episode's array digests as
the shipping machine generated them. The episodes checked here cover the scripted expert and every failure
policy of the quick profile (the shortest of each), plus expert grasps on pick-place and peg-insertion. Each kernel
runs in its own process (OpenBLAS reads ``OPENBLAS_CORETYPE`` once, when it loads); both kernels run on any x86-64
CPU (Prescott: SSE3; Haswell: AVX2). Between the two kernels every array group must match exactly. Against the
record every group but ``first_frame`` must: the record's first frames predate the fix of the reset (the previous
episode's markers and objects showed in o_0 of 239 of its 300 episodes; docs/design.md#machine-independence), and
that fix is tested below.
"""

import json
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from harness.data.identity import ARRAY_GROUPS

KERNELS = ("Prescott", "Haswell")
EXTRA_TASKS = ("pick-place-v3", "peg-insert-side-v3")  # expert grasps: the gripper opening changes a lot

pytestmark = pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                                reason="OpenBLAS kernel names are x86-64's")


def _chosen_episodes(record: dict) -> list[str]:
    lengths, policies = record["episode_lengths"], record["episode_policies"]
    shortest = {}
    for eid in sorted(lengths):
        key = policies[eid]
        if key not in shortest or lengths[eid] < lengths[shortest[key]]:
            shortest[key] = eid
    for task in EXTRA_TASKS:
        experts = [e for e in sorted(lengths) if e.startswith(task + "/") and policies[e] == "expert"]
        shortest[task] = min(experts, key=lambda e: lengths[e])
    return sorted(set(shortest.values()))


def _regenerate(kernel: str, episodes: list[str], tmp_path) -> dict:
    env = dict(os.environ, OPENBLAS_CORETYPE=kernel, HARNESS_CACHE=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-m", "harness.data.reproduce", "--profile", "quick", *episodes],
                         env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"OPENBLAS_CORETYPE={kernel}: {out.stderr[-2000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_quick_episodes_regenerate_bit_for_bit_under_two_blas_kernels(tmp_path):
    from harness.config import data_config_for, load_profile
    from harness.reference_checkpoints import dataset_records

    recipe = data_config_for(load_profile("quick")).recipe_hash()
    records = dataset_records("quick", recipe)
    assert records, f"no shipped dataset record for the quick recipe {recipe}"
    record = records[sorted(records)[0]]
    episodes = _chosen_episodes(record)
    assert {record["episode_policies"][e] for e in episodes} == \
        {"expert", *load_profile("quick").data.failure_policies}
    with ThreadPoolExecutor(len(KERNELS)) as pool:
        runs = dict(zip(KERNELS, pool.map(lambda k: _regenerate(k, episodes, tmp_path), KERNELS)))
    # the two kernels really order the BLAS sum differently here, so agreement below is not by accident
    assert runs["Prescott"]["blas_fingerprint"] != runs["Haswell"]["blas_fingerprint"]
    between = [f"{eid} {group}" for eid in episodes for group in ARRAY_GROUPS
               if runs["Prescott"]["digests"][eid][group] != runs["Haswell"]["digests"][eid][group]]
    assert not between, "the two BLAS kernels generate different episodes: " + "; ".join(between)
    for content, rec in records.items():  # every machine's dataset the shipped checkpoints were trained on
        differences = [f"{eid} {group}" for eid in episodes for group in ARRAY_GROUPS if group != "first_frame"
                       and runs["Haswell"]["digests"][eid][group] != rec["episodes"][eid][group]]
        assert not differences, f"regenerated episodes differ from the shipped dataset record {content}: " + \
            "; ".join(differences)


def test_an_episode_does_not_depend_on_the_episode_before_it_in_the_process():
    """Generation reuses one simulator per task in a worker process, and which episode ran before depends on how
    shards were dealt to workers. push-v3 moves its goal marker after its reset's forward pass, so without one
    more forward pass the first frame drew the previous episode's marker (push-v3/0009 after 0008: 2 pixels of
    the corner view, 21 of the wrist view). Recorded after another episode, or first, an episode is the same."""
    import numpy as np

    from harness.config import data_config_for, load_profile
    from harness.data import generate
    from harness.data.identity import episode_digests
    from harness.data.plan import plan_episodes

    cfg = data_config_for(load_profile("quick"))
    plans = {p.episode_id: p for p in plan_episodes(cfg)}

    def last_of(sequence):
        generate._WORKER_ENV.clear()  # a new worker process: a new simulator per task
        env = generate._backend(cfg)
        for eid in sequence:
            rec = generate._record_planned(env, cfg, plans[eid])
        return rec

    alone, after = last_of(["push-v3/0009"]), last_of(["push-v3/0008", "push-v3/0009"])
    for view in alone.frames:
        assert np.array_equal(alone.frames[view], after.frames[view]), view
    assert episode_digests(alone) == episode_digests(after)
    generate._WORKER_ENV.clear()

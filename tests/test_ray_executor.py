"""The Ray executor on a real local Ray cluster (2 CPUs): same results as the local executor, streaming, a killed
worker replaced without losing a job, a job's own exception raised in the caller, a crashing job given up."""

from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from harness.config import load_profile  # noqa: E402
from harness.errors import ConfigError  # noqa: E402
from harness.policy_eval.episodes import REAL, REPLAY, EvalEpisode, Job, cut_jobs  # noqa: E402
from harness.policy_eval.executors import LocalExecutor, make_executor  # noqa: E402
from harness.policy_eval.worker import EvalWorker, JobResult, ModelSpec, WorkerSpec  # noqa: E402
from harness.results import EXECUTION_FIELDS, EXECUTION_METRICS  # noqa: E402
from harness.world_model import LoadContext  # noqa: E402

VIEWS = ("corner", "gripperPOV")
TASKS = ("reach-v3", "drawer-close-v3", "button-press-topdown-v3")


@pytest.fixture(scope="module")
def ray_cluster():
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def spec() -> WorkerSpec:
    ctx = LoadContext(profile=load_profile("smoke"))
    return WorkerSpec(env="metaworld", resolution=32, views=VIEWS, third_person_view="corner", chunk=4,
                      policies={"expert": "expert", "noise-0.5": "noise-0.5"},
                      models={"oracle": ModelSpec("oracle", None, ctx), "copy-last": ModelSpec("copy-last", None, ctx)})


@pytest.fixture(scope="module")
def executor(ray_cluster):
    ex = make_executor("ray", workers=2)
    yield ex
    ex.close()
    assert ray.is_initialized(), "an executor does not shut down a Ray it did not start"


@pytest.fixture(scope="module")
def local(spec):
    ex = LocalExecutor()
    yield ex
    ex.close()


def episodes(n_chunks: int, seeds=(0, 1)) -> list[EvalEpisode]:
    return [EvalEpisode(t, s, f"do {t}", n_chunks) for t in TASKS for s in seeds]


def real_jobs() -> list[Job]:
    eps = episodes(5)
    return cut_jobs(REAL, "expert", eps, 2) + cut_jobs(REAL, "noise-0.5", eps, 3)


def replay_jobs(real: list[JobResult], jobs: list[Job], model: str) -> list[Job]:
    """Each real job's episodes imagined by ``model`` from their real o_0, fed the actions the policy took."""
    by_key = {r.key: r for r in real}
    out = []
    for job in jobs:
        r = by_key[job.key]
        frames = {v: np.stack([a[f"start/{v}"] for a in r.arrays]) for v in VIEWS}
        actions = np.stack([a["actions"] for a in r.arrays])
        out.append(Job(REPLAY, job.policy, job.episodes, model, frames, actions))
    return out


def comparable(result: JobResult) -> dict:
    return {"key": result.key, "kind": result.kind, "policy": result.policy, "model": result.model,
            "records": [{k: v for k, v in rec.items() if k not in EXECUTION_FIELDS} for rec in result.records]}


def assert_same(a: JobResult, b: JobResult) -> None:
    assert comparable(a) == comparable(b)
    assert len(a.arrays) == len(b.arrays)
    for x, y in zip(a.arrays, b.arrays):
        assert sorted(x) == sorted(y), a.key
        for name in x:
            assert x[name].dtype == y[name].dtype and np.array_equal(x[name], y[name]), f"{a.key}: {name}"


def by_key(results) -> dict[str, JobResult]:
    out = {}
    for r in results:
        assert r.key not in out, f"job {r.key} yielded twice"
        out[r.key] = r
    return out


@pytest.fixture(scope="module")
def reference(local, spec):
    """The local executor's results: real jobs and their replays on the oracle and on copy-last."""
    jobs = real_jobs()
    real = list(local.run(spec, jobs))
    replays = replay_jobs(real, jobs, "oracle") + replay_jobs(real, jobs, "copy-last")
    return jobs, by_key(real), replays, by_key(local.run(spec, replays))


def test_ray_gives_the_local_results(executor, spec, reference):
    jobs, real, replays, imagined = reference
    got = by_key(executor.run(spec, jobs))
    assert set(got) == set(real)
    for key in real:
        assert_same(got[key], real[key])
        assert all(a.flags.writeable for arrays in got[key].arrays for a in arrays.values()), \
            "results are writable arrays, as the local executor's are (not read-only object-store views)"
    assert {r.worker for r in got.values()} <= {"ray-0", "ray-1"}
    got = by_key(executor.run(spec, replays))
    assert set(got) == set(imagined)
    for key in imagined:
        assert_same(got[key], imagined[key])
    # the oracle fed the simulator's own actions reaches the simulator's verdict: the frames and actions that
    # went through the object store are the real ones
    for job in replays:
        if job.model == "oracle":
            real_job = f"{REAL}|simulator|{job.policy}|{job.key.split('|', 3)[3]}"
            assert [r["model_success"] for r in got[job.key].records] == \
                   [r["success"] for r in real[real_job].records]
    d = executor.describe()
    assert d["executor"] == "ray" and d["workers"] == 2 and d["ray"] == ray.__version__
    assert d["retried_jobs"] == 0 and d["address"] is None


def slow_and_short_jobs(policy: str = "expert") -> list[Job]:
    """One long job first (4 episodes of 40 chunks), then short ones (one episode of 2 chunks), all of one task."""
    slow = Job(REAL, policy, tuple(EvalEpisode("reach-v3", s, "slow", 40) for s in (5, 6, 7, 8)))
    return [slow] + [Job(REAL, policy, (EvalEpisode("reach-v3", s, "short", 2),)) for s in (10, 11, 12, 13, 14)]


def warm_up(executor, spec) -> None:
    """Both actors build the reach-v3 simulator, so that job times below are the jobs' own."""
    jobs = [Job(REAL, "expert", (EvalEpisode("reach-v3", s, "warm-up", 1),)) for s in range(4)]
    assert len({r.worker for r in executor.run(spec, jobs)}) == 2


def test_results_stream_as_jobs_finish(executor, spec):
    warm_up(executor, spec)
    jobs = slow_and_short_jobs()
    it = executor.run(spec, jobs)
    t0 = time.perf_counter()
    first = next(it)
    t_first = time.perf_counter() - t0
    rest = {}
    for r in it:
        rest[r.key] = (r, time.perf_counter() - t0)
    slow, t_slow = rest[jobs[0].key]
    assert first.key != jobs[0].key, "a short job finishes (and is yielded) while the long one still runs"
    assert t_slow - t_first > 0.5 * slow.seconds, (t_first, t_slow, slow.seconds)
    assert {first.key, *rest} == {j.key for j in jobs}


def test_a_killed_worker_loses_no_job(executor, spec, local):
    jobs = slow_and_short_jobs("noise-0.5")
    expected = by_key(local.run(spec, jobs))
    retried = executor.describe()["retried_jobs"]
    warm_up(executor, spec)
    it = executor.run(spec, jobs)
    first = next(it)
    info = executor.worker_info()
    victim = next(name for name in info if name != first.worker)  # still busy with the long job
    os.kill(info[victim]["pid"], signal.SIGKILL)
    got = by_key([first, *it])
    assert set(got) == set(expected), "every job yields exactly one result"
    for key in expected:
        assert_same(got[key], expected[key])
    assert victim not in {r.worker for r in got.values() if r is not first}
    d = executor.describe()
    assert d["retried_jobs"] >= retried + 1 and d["replaced_workers"] >= 1
    assert len(executor.worker_info()) == 2, "the lost worker was replaced"


def test_a_job_exception_is_raised_with_its_key(executor, spec):
    bad = Job(REAL, "no-such-policy", (EvalEpisode("reach-v3", 0, "x", 2),))
    good = Job(REAL, "expert", (EvalEpisode("reach-v3", 3, "x", 2),))
    before = executor.describe()["retried_jobs"]
    with pytest.raises(KeyError) as err:
        list(executor.run(spec, [good, bad]))
    assert bad.key in str(err.value) and "no-such-policy" in str(err.value)
    assert executor.describe()["retried_jobs"] == before, "a job's own error is not retried"
    assert [r.key for r in executor.run(spec, [good])] == [good.key], "the workers survive a job's error"


class CrashingWorker(EvalWorker):
    """Kills its own process on every job of the policy ``noise-0.5`` (a segfaulting simulator, say)."""

    def run(self, job):
        if job.policy == "noise-0.5":
            os._exit(1)
        return super().run(job)


def test_a_job_that_kills_its_worker_every_time_is_given_up(executor, spec):
    from harness.policy_eval.ray_executor import JobFailedError, RayExecutor

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the actors cannot import this test module
    executor.close()  # its actors hold the cluster's 2 CPUs (a later run of it starts new ones)
    ok = [Job(REAL, "expert", (EvalEpisode("reach-v3", s, "x", 1),)) for s in (0, 1)]
    crash = Job(REAL, "noise-0.5", (EvalEpisode("reach-v3", 2, "x", 1),))
    ex = RayExecutor(workers=2, max_attempts=2, worker_class=CrashingWorker)
    try:
        with pytest.raises(JobFailedError, match="lost 2 times") as err:
            list(ex.run(spec, [crash, *ok]))
        assert crash.key in str(err.value)
        assert ex.describe()["replaced_workers"] == 1  # the second loss gives up instead of replacing
    finally:
        ex.close()


def test_without_ray_the_error_says_how_to_install_it(monkeypatch):
    from harness.policy_eval.ray_executor import RayExecutor

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ConfigError, match=r"pip install 'dworldeval-harness\[ray\]'"):
        RayExecutor()


# Table 1's suite; consistency, shuffle, fidelity and sensitivity go through the same runner and jobs (with
# consistency too the default suite took 27.5 min on this 2-core machine while the main job shared it)
OPEN_LOOP_SUITES = ("controllability",)


@pytest.mark.parametrize("suite", OPEN_LOOP_SUITES)
def test_every_open_loop_suite_gives_the_local_results_on_ray(suite, executor, suite_dataset, smoke_profile,
                                                             dworldeval_smoke, tmp_path):
    """One runner for every suite: the world-model suites' rollouts cut into jobs and run on Ray actors (which
    build the models again from their load contexts, a learned one included) give the local run's records and
    results, to the bit."""
    import json

    from harness.results import RunResult
    from harness.runner import run_suite

    ctx, _ = dworldeval_smoke
    kw = dict(models=["oracle", "copy-last", "dworldeval"], profile=smoke_profile, dataset=suite_dataset,
              show_progress=False, say=lambda *_: None, checkpoints={"dworldeval": ctx.checkpoint_dir})
    runs = {name: run_suite(suite, out=tmp_path / name, executor=ex, **kw)
            for name, ex in (("local", "local"), ("ray", executor))}

    def records(run):  # what the run measured: a rollout's seconds differ between executors
        recs = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
        assert all(r["seconds"] >= 0 for r in recs)
        return sorted((json.dumps({k: v for k, v in r.items() if k not in EXECUTION_FIELDS}, sort_keys=True)
                       for r in recs))

    def measured(m):
        return {k: v.to_json() for k, v in m.metrics.items() if k not in EXECUTION_METRICS}

    assert records(runs["local"]) == records(runs["ray"])
    local, remote = (RunResult.load(runs[n]) for n in ("local", "ray"))
    assert set(local.models) == set(remote.models) and len(local.models) >= 3
    for key, m in local.models.items():
        assert measured(m) == measured(remote.models[key]), key

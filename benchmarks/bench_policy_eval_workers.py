"""Episodes/s of policy evaluation with 1 and 2 local Ray workers, and with the local executor for reference.

    .venv/bin/python benchmarks/bench_policy_eval_workers.py [--profile quick] [--workers 1,2] [--repeats 2]

Two kinds of job, the same episodes for both (``--tasks`` tasks of the profile x ``--episodes-per-task`` test
seeds, ``--n-chunks`` chunks of Δ = the profile's chunk each):

- ``real``: the ``expert`` policy in the simulator (Meta-World at the profile's resolution, both dataset views),
  ``--real-batch`` episodes a job;
- ``imagined``: ``REPLAY`` jobs on the trained ``worldgym`` model of the profile's dataset (its real o_0 and the
  expert's actions, taken from the real results), ``--imagined-batch`` episodes a job.

Every worker (and the local executor) uses 1 torch thread. Each configuration is warmed up first (every worker
builds every task's simulator, loads the world model and runs one batch), so the timed runs measure the jobs, not
the start-up, which is reported beside them; the best of ``--repeats`` timed runs is the configuration's time.
Every configuration must give the local executor's results (checked; timing fields aside). Before every
configuration the load average is recorded and so is the machine's parallel capacity (how much more a CPU-bound
loop gets done in 2 processes than in 1, about 2 on 2 idle cores): on a shared machine other work takes cores
from the workers, and the speed-up can be no higher than that capacity. Ray's workers run at nice 0 here
(``--ray-niceness``; Ray's default, 15, would put them below the local executor and any other work).
Writes ``benchmarks/results/policy_eval_workers_<profile>.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ship_reference_checkpoint import cpu_model  # noqa: E402

from harness.config import data_config_for, load_profile  # noqa: E402
from harness.data.reader import DatasetReader  # noqa: E402
from harness.envs import make_env  # noqa: E402
from harness.paths import checkpoint_dir, default_dataset_dir  # noqa: E402
from harness.policy_eval.episodes import REAL, REPLAY, EvalEpisode, Job, cut_jobs, evaluation_episodes  # noqa: E402
from harness.policy_eval.executors import LocalExecutor  # noqa: E402
from harness.policy_eval.worker import JobResult, ModelSpec, WorkerSpec  # noqa: E402
from harness.runner import load_context  # noqa: E402
from harness.training import is_trained  # noqa: E402

MODEL = "worldgym"
TIMING = ("seconds", "worker")


def comparable(results: list[JobResult]) -> dict:
    """Everything of the results but their timing, by job key (arrays as bytes digests of equal content)."""
    out = {}
    for r in results:
        records = [{k: v for k, v in rec.items() if k not in TIMING} for rec in r.records]
        arrays = [{k: (a.dtype.str, a.shape, a.tobytes()) for k, a in sorted(arr.items())} for arr in r.arrays]
        out[r.key] = (r.kind, r.policy, r.model, json.dumps(records, sort_keys=True), arrays)
    return out


def replay_jobs(real: list[JobResult], episodes: list[EvalEpisode], batch: int) -> list[Job]:
    """``REPLAY`` jobs of ``batch`` episodes: each episode's real o_0 and the actions the policy took there."""
    arrays = {rec["episode"]: arr for r in real for rec, arr in zip(r.records, r.arrays)}
    out = []
    for job in cut_jobs(REAL, real[0].policy, episodes, batch):
        got = [arrays[e.key] for e in job.episodes]
        frames = {v[len("start/"):]: np.stack([a[v] for a in got]) for v in got[0] if v.startswith("start/")}
        out.append(Job(REPLAY, job.policy, job.episodes, MODEL, frames, np.stack([a["actions"] for a in got])))
    return out


def _spin(seconds: float) -> int:
    n, end = 0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        n += sum(range(1000))
    return n // 499500


def cpu_parallel_capacity(seconds: float = 2.0) -> float:
    """Loop iterations of 2 processes / those of 1 process in the same time: about 2 on 2 idle cores, about 1
    when other work holds one of them. What the 2-worker speed-up below can be at most."""
    from multiprocessing import get_context

    with get_context("spawn").Pool(2) as pool:
        one = pool.apply(_spin, (seconds,))
        two = sum(pool.map(_spin, [seconds, seconds]))
    return round(two / one, 3)


def warm_up_jobs(kind: str, jobs: list[Job]) -> list[Job]:
    """What every worker runs before the timing: one chunk of every task (``real``), one chunk of one full batch
    (``imagined``: the world model loaded and run once at the batch size of the timed jobs)."""
    if kind == "real":
        first = {}
        for j in jobs:
            for e in j.episodes:
                first.setdefault(e.task, e)
        return [Job(REAL, jobs[0].policy, (dataclasses.replace(e, seed=e.seed + 10_000, n_chunks=1),))
                for e in first.values()]
    j = max(jobs, key=lambda j: len(j.episodes))
    eps = tuple(dataclasses.replace(e, n_chunks=1) for e in j.episodes)
    return [Job(REPLAY, j.policy, eps, j.model, j.start_frames, j.actions[:, :1])]


def time_config(executor, spec: WorkerSpec, jobs: list[Job], warm: list[Job], repeats: int, reference) -> dict:
    n = sum(len(j.episodes) for j in jobs)
    load, capacity = list(os.getloadavg()), cpu_parallel_capacity()
    t0 = time.perf_counter()
    if hasattr(executor, "warm_up"):
        executor.warm_up(spec, warm)
    else:
        list(executor.run(spec, warm))
    startup = time.perf_counter() - t0
    runs, results = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        results = list(executor.run(spec, jobs))
        runs.append(time.perf_counter() - t0)
    if reference is not None and comparable(results) != comparable(reference):
        raise AssertionError(f"{executor.describe()}: results differ from the local executor's")
    best = min(runs)
    row = {"seconds": round(best, 3), "episodes_per_s": round(n / best, 3), "runs_seconds": [round(s, 3) for s in runs],
           "startup_seconds": round(startup, 2), "loadavg_before": [round(x, 2) for x in load],
           "cpu_parallel_capacity_before": capacity,
           "executor": executor.describe()}
    print(f"  {row['executor']['executor']}-{row['executor'].get('workers', 1)}: {best:.2f} s, "
          f"{row['episodes_per_s']:.2f} episodes/s (runs {row['runs_seconds']}, start-up {startup:.1f} s, "
          f"load {row['loadavg_before']}, capacity x{capacity})", flush=True)
    return row, results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="quick")
    p.add_argument("--tasks", type=int, default=8, help="the first N tasks of the profile (sorted)")
    p.add_argument("--episodes-per-task", type=int, default=2)
    p.add_argument("--n-chunks", type=int, default=30)
    p.add_argument("--real-batch", type=int, default=2, help="episodes per real job")
    p.add_argument("--imagined-batch", type=int, default=8, help="episodes per imagined job")
    p.add_argument("--workers", default="1,2", help="Ray worker counts to time")
    p.add_argument("--repeats", type=int, default=2, help="timed runs per configuration (the best is kept)")
    p.add_argument("--kinds", default="real,imagined")
    p.add_argument("--ray-niceness", type=int, default=0, help="the nice value of Ray's workers (Ray's own "
                   "default is 15, below anything else on the machine; 0 is the local executor's)")
    p.add_argument("--dataset", default=None, help="the dataset folder (default: the profile's in the cache)")
    p.add_argument("--out", default=None, help="the results file (default benchmarks/results/...)")
    args = p.parse_args()
    import ray

    torch.set_num_threads(1)
    prof = load_profile(args.profile)
    reader = DatasetReader(args.dataset or default_dataset_dir(data_config_for(prof)), verify=False)
    chunk, views, env_name = prof.eval.chunk, tuple(reader.views), reader.config["env"]
    ckpt = checkpoint_dir(MODEL, prof.name, reader.recipe_hash)
    kinds = args.kinds.split(",")
    if "imagined" in kinds and not is_trained(ckpt):
        raise SystemExit(f"{MODEL}: no finished checkpoint in {ckpt} (harness train --model {MODEL})")
    with make_env(env_name, resolution=reader.resolution, views=views) as env:
        tasks = sorted(prof.data.tasks)[:args.tasks]
        eps = evaluation_episodes(reader, env, args.episodes_per_task, args.n_chunks * chunk, chunk, tasks)
    eps = [dataclasses.replace(e, n_chunks=args.n_chunks) for e in eps]  # every episode the same length
    spec = WorkerSpec(env=env_name, resolution=reader.resolution, views=views, third_person_view=views[0],
                      chunk=chunk, policies={"expert": "expert"},
                      models={MODEL: ModelSpec(MODEL, None, load_context(prof, reader, ckpt))}, threads=1)
    workers = [int(w) for w in args.workers.split(",")]
    os.environ["RAY_worker_niceness"] = str(args.ray_niceness)  # read by the raylet that ray.init starts
    ray.init(num_cpus=max(max(workers), os.cpu_count() or 1), include_dashboard=False, logging_level="warning")
    from harness.policy_eval.ray_executor import RayExecutor

    real_jobs = cut_jobs(REAL, "expert", eps, args.real_batch)
    out = {"profile": prof.name, "dataset": reader.root.name, "recipe_hash": reader.recipe_hash, "env": env_name,
           "resolution": reader.resolution, "views": list(views), "chunk": chunk, "n_chunks": args.n_chunks,
           "tasks": tasks, "episodes": len(eps), "kinds": {},
           "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
           "cpu_parallel_capacity_at_start": cpu_parallel_capacity()}
    print(f"{len(eps)} episodes of {args.n_chunks} chunks over {len(tasks)} tasks; load average "
          f"{out['loadavg_at_start']}; 2 processes do x{out['cpu_parallel_capacity_at_start']} the work of 1",
          flush=True)
    local = LocalExecutor()
    reference_real = list(local.run(spec, real_jobs))  # the imagined jobs' start frames and actions
    for kind in kinds:
        jobs = real_jobs if kind == "real" else replay_jobs(reference_real, eps, args.imagined_batch)
        print(f"{kind}: {len(jobs)} jobs", flush=True)
        rows = {}
        rows["local"], reference = time_config(local, spec, jobs, warm_up_jobs(kind, jobs), args.repeats, None)
        for w in workers:
            ex = RayExecutor(workers=w)
            try:
                rows[f"ray-{w}"], _ = time_config(ex, spec, jobs, warm_up_jobs(kind, jobs), args.repeats, reference)
            finally:
                ex.close()
        entry = {"jobs": len(jobs), "episodes_per_job": len(jobs[0].episodes), "policy": "expert",
                 "model": None if kind == "real" else MODEL, "configs": rows}
        if "ray-1" in rows and "ray-2" in rows:
            entry["speedup_2_vs_1"] = round(rows["ray-1"]["seconds"] / rows["ray-2"]["seconds"], 3)
            entry["speedup_2_vs_local"] = round(rows["local"]["seconds"] / rows["ray-2"]["seconds"], 3)
            # what 2 processes could do over 1 while these ran: the speed-up's ceiling on this machine then
            entry["cpu_parallel_capacity"] = round(min(rows["ray-1"]["cpu_parallel_capacity_before"],
                                                       rows["ray-2"]["cpu_parallel_capacity_before"]), 3)
            print(f"  {kind}: 2 vs 1 Ray workers x{entry['speedup_2_vs_1']}, 2 vs local x{entry['speedup_2_vs_local']}",
                  flush=True)
        out["kinds"][kind] = entry
    local.close()
    ray.shutdown()
    out["loadavg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    out["cpu_parallel_capacity_at_end"] = cpu_parallel_capacity()
    cpus = os.cpu_count() or 1
    # a 1-minute load average above half a core before the benchmark started: other work shared the cores
    out["other_load_present"] = bool(out["loadavg_at_start"][0] > 0.5)
    out["machine"] = {"cpu": cpu_model(), "cpus": cpus, "torch_threads_per_worker": spec.threads,
                      "ray": ray.__version__, "ray_worker_niceness": args.ray_niceness,
                      "python": platform.python_version(), "torch": torch.__version__}
    out["command"] = ("python benchmarks/bench_policy_eval_workers.py " + " ".join(sys.argv[1:])).strip()
    path = Path(args.out) if args.out else \
        Path(__file__).resolve().parent / "results" / f"policy_eval_workers_{prof.name}.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

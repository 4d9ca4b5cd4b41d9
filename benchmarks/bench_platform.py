"""A platform's measured facts: scripted-expert success per task, failure-policy success, speed per view count.

    .venv/bin/python benchmarks/bench_platform.py --env libero --seeds 10
    .venv/bin/python benchmarks/bench_platform.py --env maniskill --tasks PickCube-v1,StackCube-v1,PushCube-v1,\
        PegInsertionSide-v1 --failure-tasks PickCube-v1,StackCube-v1,PushCube-v1,PegInsertionSide-v1 --failure-seeds 3
    ... --sections speed      # re-measure one part; the others are kept from the existing file
    .venv/bin/python benchmarks/bench_platform.py --env maniskill --tasks TwoRobotStackCube-v1 --seeds 20 \
        --failure-tasks TwoRobotStackCube-v1 --failure-seeds 10 --views base_camera,hand_camera,right_hand_camera \
        --out benchmarks/results/platform_maniskill_bimanual.json

Writes ``benchmarks/results/platform_<env>.json``:
- ``expert``: per task the expert's success rate over seeds 0..N-1 (the simulator's verdict, the episode rules
  of ``harness.data.episode``), mean episode length, and which milestones the labels reached;
  tasks the expert does not cover are listed with their family;
- ``failure_policies``: success rate of each suboptimal policy of the quick profile on ``--failure-tasks``;
- ``speed``: env creation and reset seconds, and steps/s with 0, 1, ... all ``--views`` rendered at each
  resolution (expert actions, one process).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from harness.config import load_profile
from harness.data.episode import record_episode
from harness.envs import env_backend_class, make_env
from harness.policies import make_policy
from harness.policies.base import Observation


def _versions(env_name: str) -> dict:
    out = {"python": platform.python_version(), "machine": platform.machine()}
    for pkg in env_backend_class(env_name).requirements + ("numpy",):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def expert_success(env, tasks, seeds: int, hold: int) -> dict:
    table = {}
    for task in tasks:
        spec = env.task_spec(task)
        if not env.expert_policy().supports(spec):
            table[task] = {"covered": False, "family": spec.family}
            continue
        t0 = time.perf_counter()
        recs = [record_episode(env, make_policy("expert", env), task, s, (), spec.max_steps, hold) for s in range(seeds)]
        table[task] = {"covered": True, "family": spec.family, "n": seeds,
                       "success_rate": sum(r.success for r in recs) / seeds,
                       "mean_length": float(np.mean([r.length for r in recs])),
                       "milestones_reached": sorted({round(float(p), 1) for r in recs for p in r.progress}),
                       "seconds": round(time.perf_counter() - t0, 1)}
        print(f"{task}: expert {table[task]['success_rate']:.2f} ({seeds} seeds, {table[task]['seconds']} s)", flush=True)
    return table


def failure_success(env, tasks, policies, seeds: int, hold: int) -> dict:
    out = {}
    for spec_name in policies:
        wins, n = 0, 0
        for task in tasks:
            spec = env.task_spec(task)
            for s in range(seeds):
                wins += record_episode(env, make_policy(spec_name, env), task, s, (), spec.max_steps, hold).success
                n += 1
        out[spec_name] = {"success_rate": wins / n, "n": n}
        print(f"{spec_name}: success {wins}/{n}", flush=True)
    return out


def speed(env_name: str, task: str, resolutions, views_all, steps: int) -> dict:
    out = {}
    for res in resolutions:
        t0 = time.perf_counter()
        env = make_env(env_name, resolution=res, views=views_all)
        env.reset(task, 0)
        created = time.perf_counter() - t0
        t0 = time.perf_counter()
        env.reset(task, 1)
        reset_s = time.perf_counter() - t0
        row = {"create_and_first_reset_s": round(created, 2), "reset_s": round(reset_s, 3)}
        for n_views in range(len(views_all) + 1):
            views = views_all[:n_views]
            pol = make_policy("expert", env)
            pol.reset(task, 0)
            r = env.reset(task, 0)
            if views:
                env.render(views)  # first render builds the GL context and uploads the scene
            t0 = time.perf_counter()
            for t in range(steps):
                r = env.step(pol.act(Observation(state=r.state, step=t), ""))
                if views:
                    env.render(views)
            row[f"steps_per_s_{n_views}_views"] = round(steps / (time.perf_counter() - t0), 1)
        env.close()
        out[f"{res}"] = row
        print(f"{res}²: {row}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="libero")
    ap.add_argument("--tasks", default="libero_object,libero_spatial,libero_goal,libero_10")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--failure-tasks", default="libero_object")
    ap.add_argument("--failure-seeds", type=int, default=3)
    ap.add_argument("--speed-steps", type=int, default=100)
    ap.add_argument("--views", help="comma-separated views (default: the platform's data_defaults views)")
    ap.add_argument("--out")
    ap.add_argument("--sections", default="expert,failures,speed",
                    help="which parts to measure; the others are kept from the existing output file")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / f"platform_{args.env}.json"
    old = json.loads(out.read_text()) if out.exists() else {}
    profile = load_profile("quick")
    backend = env_backend_class(args.env)
    views = tuple(args.views.split(",")) if args.views else tuple(backend.data_defaults.get("views", ()))
    t_start = time.perf_counter()
    with make_env(args.env, resolution=64, views=views) as env:
        tasks = env.expand_task_names(args.tasks.split(","))
        failure_tasks = env.expand_task_names(args.failure_tasks.split(","))
        speed_task = failure_tasks[0]
        expert = (expert_success(env, tasks, args.seeds, profile.data.success_hold) if "expert" in sections
                  else old["expert"])
        failures = (failure_success(env, failure_tasks, profile.data.failure_policies, args.failure_seeds,
                                    profile.data.success_hold) if "failures" in sections
                    else old["failure_policies"]["rates"])
    covered = [t for t, r in expert.items() if r["covered"]]
    doc = {
        "env": args.env, "versions": _versions(args.env), "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "how": "benchmarks/bench_platform.py (one process, 2-core CPU, MUJOCO_GL as set; fast render settings)",
        "expert_summary": {"tasks": len(tasks), "covered": len(covered),
                           "mean_success_covered": float(np.mean([expert[t]["success_rate"] for t in covered])) if covered else None},
        "expert": expert,
        "failure_policies": {"tasks": args.failure_tasks if "failures" in sections else old["failure_policies"]["tasks"],
                             "seeds_per_task": args.failure_seeds if "failures" in sections
                             else old["failure_policies"]["seeds_per_task"], "rates": failures},
        "speed": ({"task": speed_task, "views": list(views),
                   "rows": speed(args.env, speed_task, (64, 128), views, args.speed_steps)}
                  if "speed" in sections else old["speed"]),
        "sections_measured_this_call": sorted(sections),
        "total_seconds_this_call": None,
    }
    doc["total_seconds_this_call"] = round(time.perf_counter() - t_start, 1)
    out.write_text(json.dumps(doc, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

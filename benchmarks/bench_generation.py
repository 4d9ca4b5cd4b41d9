"""Generation throughput: the harness's episode recording against raw ``mujoco.Renderer`` rendering.

For each resolution and view count, the same expert action sequence is replayed through
(a) the harness path (``harness.data.episode.record_episode``'s work: step, progress label, render every view,
    exact state snapshot) and
(b) a bare loop over the same Meta-World env with a plain ``mujoco.Renderer`` (same fast settings, same views)
in the same run, interleaved, best of ``--repeats``. The figure is the ratio (a)/(b) (target >= 0.8).
Also measures the speed-up of the fast render settings (shadows, offscreen AA, reflections off) at 64², 1 view.

Writes ``benchmarks/results/generation.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from harness.envs import make_env  # noqa: E402
from harness.policies import make_policy  # noqa: E402
from harness.policies.base import Observation  # noqa: E402

TASK, SEED = "pick-place-v3", 0
VIEWS = ("corner", "gripperPOV", "topview")


def expert_actions(n: int) -> np.ndarray:
    with make_env("metaworld", resolution=16, views=("corner",)) as env:
        pol = make_policy("expert", env)
        pol.reset(TASK, SEED)
        r = env.reset(TASK, SEED)
        out = []
        for t in range(n):
            a = pol.act(Observation(r.state, step=t), "")
            out.append(a)
            r = env.step(a)
    return np.stack(out)


def harness_steps_per_s(env, actions, views) -> float:
    env.reset(TASK, SEED)
    env.render(views)  # renderer creation outside the timing
    env.reset(TASK, SEED)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
        env.render(views)
        env.get_state()
    return len(actions) / (time.perf_counter() - t0)


def raw_steps_per_s(env, renderer, actions, views) -> float:
    raw = env.raw_env
    env.reset(TASK, SEED)
    t0 = time.perf_counter()
    for a in actions:
        raw.step(a)
        for v in views:
            renderer.update_scene(raw.data, camera=v)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            renderer.render()
    return len(actions) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--resolutions", default="32,64,128")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "generation.json"))
    args = ap.parse_args()
    actions = expert_actions(args.steps)
    rows = []
    for res in [int(r) for r in args.resolutions.split(",")]:
        env = make_env("metaworld", resolution=res, views=VIEWS)
        env.reset(TASK, SEED)
        env.raw_env.model.vis.quality.offsamples = 0  # same fast settings as the harness, set before creation
        renderer = mujoco.Renderer(env.raw_env.model, res, res)
        for n_views in (1, 2, 3):
            views = VIEWS[:n_views]
            h, r = [], []
            for _ in range(args.repeats):
                h.append(harness_steps_per_s(env, actions, views))
                r.append(raw_steps_per_s(env, renderer, actions, views))
            row = {"resolution": res, "views": list(views), "harness_steps_per_s": round(max(h), 1),
                   "raw_renderer_steps_per_s": round(max(r), 1), "ratio": round(max(h) / max(r), 3)}
            print(row, flush=True)
            rows.append(row)
        renderer.close()
        env.close()

    # fast render settings vs MuJoCo's defaults (4096² shadow map, 4x offscreen AA, reflections)
    speed = {}
    for fast in (False, True):
        env = make_env("metaworld", resolution=64, views=("corner",), fast_render=fast)
        speed[fast] = max(harness_steps_per_s(env, actions[:40], ("corner",)) for _ in range(2))
        env.close()
    out = {
        "benchmark": "generation throughput (single process)",
        "task": TASK, "steps": args.steps, "repeats": args.repeats,
        "platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"), "mujoco": mujoco.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "rows": rows,
        "fast_render_speedup_64px_1view": {"default_settings_steps_per_s": round(speed[False], 1),
                                           "fast_settings_steps_per_s": round(speed[True], 1),
                                           "speedup": round(speed[True] / speed[False], 2)},
        "min_ratio": min(r["ratio"] for r in rows),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps(out["fast_render_speedup_64px_1view"]), "min ratio", out["min_ratio"], "->", args.out)


if __name__ == "__main__":
    main()

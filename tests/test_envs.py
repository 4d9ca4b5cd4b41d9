"""Meta-World backend: determinism, bit-exact replay, exact state restore, views, errors, inverses."""

import numpy as np
import pytest

from harness.envs import MILESTONES, make_env
from harness.errors import ConfigError, UnknownNameError
from harness.policies import make_policy
from harness.policies.base import Observation


def _rollout(env, task, seed, actions=None, n=30, policy="noise-0.5"):
    """Reset and run ``actions`` (or a noisy expert for ``n`` steps); return frames, qpos, actions."""
    r = env.reset(task, seed)
    frames, qpos, taken = [env.render()], [env.raw_env.data.qpos.copy()], []
    pol = make_policy(policy, env)
    pol.reset(task, seed)
    for t in range(n if actions is None else len(actions)):
        a = pol.act(Observation(r.state, step=t), "") if actions is None else actions[t]
        r = env.step(a)
        taken.append(a)
        frames.append(env.render())
        qpos.append(env.raw_env.data.qpos.copy())
    return frames, np.stack(qpos), np.stack(taken)


def _same_frames(a, b):
    return all(np.array_equal(x[v], y[v]) for x, y in zip(a, b) for v in x)


def test_reset_is_deterministic_across_env_objects(env):
    r1 = env.reset("pick-place-v3", 7)
    q1 = env.raw_env.data.qpos.copy()
    env.reset("pick-place-v3", 8)  # another episode in between must not leak into the next reset
    env.reset("push-v3", 7)
    r2 = env.reset("pick-place-v3", 7)
    assert np.array_equal(q1, env.raw_env.data.qpos) and np.array_equal(r1.state, r2.state)
    with make_env("metaworld", resolution=32) as fresh:
        r3 = fresh.reset("pick-place-v3", 7)
        assert np.array_equal(r1.state, r3.state)
    other = env.reset("pick-place-v3", 9)
    assert not np.array_equal(r1.state, other.state), "different seeds must place objects differently"


def test_replay_is_bit_exact_on_a_fresh_env(env):
    frames, qpos, actions = _rollout(env, "pick-place-v3", 3, n=40)
    with make_env("metaworld", resolution=32, views=("corner", "gripperPOV")) as fresh:
        frames2, qpos2, _ = _rollout(fresh, "pick-place-v3", 3, actions=actions)
    assert np.array_equal(qpos, qpos2)
    assert _same_frames(frames, frames2)


def test_state_restore_is_exact(env):
    frames, qpos, actions = _rollout(env, "drawer-open-v3", 1, n=50)
    env.reset("drawer-open-v3", 1)
    for a in actions[:20]:
        env.step(a)
    snap = env.get_state()
    env.reset("push-v3", 5)  # restoring must also bring back the task and its placements
    env.set_state(snap)
    assert np.array_equal(env.raw_env.data.qpos, qpos[20])
    assert np.array_equal(env.render()["corner"], frames[20]["corner"])
    for k, a in enumerate(actions[20:], start=21):
        env.step(a)
        assert np.array_equal(env.raw_env.data.qpos, qpos[k]), f"diverged at step {k}"
    assert np.array_equal(env.render()["gripperPOV"], frames[-1]["gripperPOV"])


def test_render_shapes_and_views(env):
    env.reset("reach-v3", 0)
    frames = env.render(["corner", "gripperPOV", "topview"])
    for v, img in frames.items():
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 0, v
    with pytest.raises(UnknownNameError, match="gripperPOV"):
        env.render(["gripperPOW"])


def test_corner_view_is_turned_upright():
    """The corner camera's image up points to world down; the backend rolls it by 180 degrees."""
    import mujoco

    with make_env("metaworld", resolution=32, views=("corner",)) as e:
        e.reset("reach-v3", 0)
        ours = e.render()["corner"]
        raw = mujoco.Renderer(e.raw_env.model, 32, 32)
        raw.update_scene(e.raw_env.data, camera="corner")
        raw.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        raw.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        assert np.array_equal(ours, raw.render()[::-1, ::-1])
        raw.close()


def test_unknown_task_and_bad_config_errors(env):
    with pytest.raises(UnknownNameError, match="Did you mean: pick-place-v3"):
        env.reset("pick-plac-v3", 0)
    with pytest.raises(ConfigError, match="resolution"):
        make_env("metaworld", resolution=2)
    with pytest.raises(UnknownNameError, match="Unknown environment"):
        make_env("metaworl")
    env.reset("reach-v3", 0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))


def test_action_bounds_and_inverse(env):
    low, high = env.action_bounds()
    assert np.array_equal(low, -np.ones(4)) and np.array_equal(high, np.ones(4))
    chunk = np.array([[0.1, 0.2, 0.3, -1.0], [0.4, 0.5, 0.6, 1.0]], dtype=np.float32)
    inv = env.inverse_chunk(chunk)
    np.testing.assert_array_equal(inv, np.array([[-0.4, -0.5, -0.6, 1.0], [-0.1, -0.2, -0.3, -1.0]], np.float32))
    # away from the workspace bounds, a forward chunk then its inverse returns the hand to where it was
    env.reset("reach-v3", 0)
    hand0 = env.raw_env.tcp_center.copy()
    for a in np.concatenate([chunk, inv]):
        env.step(np.concatenate([a[:3], [-1.0]]))
    for _ in range(10):
        env.step(np.array([0, 0, 0, -1.0]))
    assert np.linalg.norm(env.raw_env.tcp_center - hand0) < 0.01


def test_reset_progress_is_a_milestone_and_not_success(env):
    for task in env.task_names():
        r = env.reset(task, 0)
        assert r.progress in MILESTONES and not r.success and r.progress < 1.0, task


def test_torch_imports_after_rendering_do_not_crash():
    """Mesa's llvmpipe and triton both carry LLVM: rendering first and importing torchvision after (what
    `harness run` does when it generates its dataset) must not segfault."""
    import subprocess
    import sys

    code = ("from harness.envs import make_env\n"
            "e = make_env('metaworld', resolution=32, views=('corner',))\n"
            "e.reset('reach-v3', 0); e.render(('corner',)); e.close()\n"
            "import torchvision, lpips\nprint('ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", (proc.returncode, proc.stderr[-1500:])

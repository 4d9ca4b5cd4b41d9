"""Training frames for the success judge from the learned policies themselves (``[judge] policy_episodes``).

A judge trained on the dataset alone sees experts, which succeed, and scripted failures (noise, stalling, an
early release). The learned policies fail differently, in ways those frames never show: at quick, on push-v3 (7%
real success) both judges trained on the dataset alone call all 30 of the policies' final frames successful, and
the predicate judge reads the puck six times closer to its goal than it is
(``benchmarks/results/judge_on_policy_finals_quick.json``).
So the judge also learns from the simulator rollouts of the policies it will be asked about, on **train-split
seeds** (the evaluation runs on test seeds, which it never sees), labelled by the simulator: the success flag at
every chunk boundary and, for the predicate judge, the goal distance there.

Everything is recomputed from the policies' checkpoints when the judge trains (deterministic: the policies act
batch-invariantly and the simulator is reset by seed), so nothing new is stored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.data.reader import DatasetReader
from harness.judges import JudgeError
from harness.judges.evaluation import SplitFrames


def train_seeds(reader: DatasetReader, per_task: int) -> dict[str, list[int]]:
    """The first ``per_task`` seeds of each task's train-split episodes (by episode id)."""
    seeds: dict[str, list[int]] = {}
    for ref in sorted(reader.episodes(split="train"), key=lambda r: r.episode_id):
        mine = seeds.setdefault(ref.task, [])
        if len(mine) < per_task and ref.seed not in mine:
            mine.append(int(ref.seed))
    return seeds


def policy_rollout_frames(reader: DatasetReader, policy_dirs: list[Path], per_task: int, max_steps: int,
                          view: str, env, goal: bool, clip: float, say=print) -> SplitFrames:
    """Each policy of ``policy_dirs`` on ``per_task`` train seeds of every task, for the task's horizon capped at
    ``max_steps`` (0: uncapped), chunk by chunk: the ``view`` frame, flag (and with ``goal``, log(d / r)) at every
    chunk boundary, the last one marked final."""
    from harness.judges.evaluation import goal_log_ratios
    from harness.policies.learned import load_policy

    if not policy_dirs:
        raise JudgeError("[judge] policy_episodes > 0: the judge trains on the learned policies' rollouts, but it "
                         "was given no policy to roll out (ensure_success_judge trains the profile's policies first; "
                         "or set [judge] policy_episodes = 0)")
    seeds = train_seeds(reader, per_task)
    frames, success, final, instructions, tasks, ratios = [], [], [], [], [], []
    for directory in policy_dirs:
        policy = load_policy(directory)
        views = tuple(dict.fromkeys((*policy.views, view)))
        succeeded = 0
        for task, task_seeds in sorted(seeds.items()):
            spec = env.task_spec(task)
            horizon = spec.max_steps if max_steps <= 0 else min(spec.max_steps, max_steps)
            for seed in task_seeds:
                res = env.reset(task, seed)
                seen = env.render(views)
                ep_frames, ep_flags, ep_states, t = [seen[view]], [bool(res.success)], [env.get_state().physics], 0
                while t < horizon:
                    chunk = policy.act_batch({v: seen[v][None] for v in policy.views}, [spec.instruction])[0]
                    for a in chunk[:horizon - t]:
                        res = env.step(a)
                        t += 1
                    seen = env.render(views)
                    ep_frames.append(seen[view])
                    ep_flags.append(bool(res.success))
                    ep_states.append(env.get_state().physics)
                flags = np.array(ep_flags)
                succeeded += int(flags[-1])
                frames.append(np.stack(ep_frames))
                success.append(flags)
                final.append(np.arange(len(flags)) == len(flags) - 1)
                instructions += [spec.instruction] * len(flags)
                tasks += [task] * len(flags)
                if goal:
                    ratios.append(goal_log_ratios(env, f"{policy.name}/{task}/seed-{seed}", task, seed,
                                                  np.stack(ep_states), flags, clip))
        say(f"success judge: {policy.name} on {sum(map(len, seeds.values()))} train seeds: {succeeded} succeed")
    return SplitFrames(frames=np.concatenate(frames), success=np.concatenate(success), final=np.concatenate(final),
                       instructions=instructions, tasks=tasks, episodes=len(final),
                       goal_log_ratio=np.concatenate(ratios) if goal else None)


def joined(a: SplitFrames, b: SplitFrames) -> SplitFrames:
    """The frames of ``a`` followed by those of ``b``."""
    ratio = None if a.goal_log_ratio is None else np.concatenate([a.goal_log_ratio, b.goal_log_ratio])
    return SplitFrames(frames=np.concatenate([a.frames, b.frames]), success=np.concatenate([a.success, b.success]),
                       final=np.concatenate([a.final, b.final]), instructions=a.instructions + b.instructions,
                       tasks=a.tasks + b.tasks, episodes=a.episodes + b.episodes, goal_log_ratio=ratio)

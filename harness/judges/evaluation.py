"""How good a success judge is on a dataset split: accuracy, Brier score and calibration, per task.

Ground truth is the simulator's success flag of every frame (``Episode.sim_success``); the *final frames* are
each episode's last frame, whose flag is the episode's verdict (D_succ / D_fail) and the kind of frame the suites
ask the judge about. Calibration:

    Brier = mean((p − y)²)
    ECE   = Σ_b (n_b / N) · |mean(y)_b − mean(p)_b|    over 10 equal-width bins of p in [0, 1]

(the reliability of the success probability itself; the last bin holds p = 1). Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.data.reader import DatasetReader, EpisodeRef

ECE_BINS = 10


def brier_score(p: np.ndarray, y: np.ndarray) -> float:
    p, y = np.asarray(p, np.float64), np.asarray(y, np.float64)
    return float(np.mean((p - y) ** 2)) if len(p) else float("nan")


def expected_calibration_error(p: np.ndarray, y: np.ndarray, bins: int = ECE_BINS) -> float:
    """ECE of success probabilities ``p`` against labels ``y`` over ``bins`` equal-width bins (NaN if empty)."""
    p, y = np.asarray(p, np.float64), np.asarray(y, np.float64)
    if not len(p):
        return float("nan")
    which = np.minimum((p * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        inside = which == b
        if inside.any():
            total += inside.sum() / len(p) * abs(y[inside].mean() - p[inside].mean())
    return float(total)


def binary_summary(p: np.ndarray, y: np.ndarray, threshold: float = 0.5) -> dict:
    """n, share of positives, accuracy (and that of always answering the majority class), balanced accuracy,
    Brier score and ECE of probabilities ``p`` against bool labels ``y``."""
    p, y = np.asarray(p, np.float64), np.asarray(y, bool)
    n = int(len(p))
    if n == 0:
        return {"n": 0}
    hit = (p >= threshold) == y
    pos = float(y.mean())
    recalls = [float(hit[y == c].mean()) for c in (True, False) if (y == c).any()]
    return {"n": n, "positive_share": round(pos, 4), "accuracy": round(float(hit.mean()), 4),
            "majority_accuracy": round(max(pos, 1.0 - pos), 4),
            "balanced_accuracy": round(float(np.mean(recalls)), 4),
            "brier": round(brier_score(p, y), 4), "ece": round(expected_calibration_error(p, y), 4)}


def fit_temperature(logits: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None, low: float = 0.05,
                    high: float = 20.0) -> float:
    """The temperature T in [low, high] that minimises the (``weights``-weighted) mean log loss of
    sigmoid(logits / T) against ``y`` (golden-section search on log T: the loss is unimodal there). 1.0 when
    there is nothing to fit (one class)."""
    z, y = np.asarray(logits, np.float64), np.asarray(y, np.float64)
    if not len(z) or y.min() == y.max():
        return 1.0
    w = np.ones_like(z) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()

    def loss(log_t: float) -> float:
        s = z / np.exp(log_t)
        return float(np.sum(w * (np.logaddexp(0.0, s) - y * s)))  # softplus(s) − y·s, the stable log loss

    a, b = np.log(low), np.log(high)
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = loss(c), loss(d)
    for _ in range(60):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = loss(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = loss(d)
    return float(np.exp((a + b) / 2.0))


@dataclass
class SplitFrames:
    """The frames of one view of a dataset split with the simulator's per-frame success flag."""

    frames: np.ndarray  # uint8 (N, H, W, 3)
    success: np.ndarray  # bool (N,)
    final: np.ndarray  # bool (N,): the episode's last frame
    instructions: list[str]  # one per frame
    tasks: list[str]  # one per frame
    episodes: int
    #: float64 (N,): log(d / r) of the distance d the task's success predicate thresholds at radius r, read from
    #: the simulator at each frame's recorded state (``load_split_frames(..., env=...)``); None when not asked for
    goal_log_ratio: np.ndarray | None = None


def goal_log_ratios(env, episode: str, task: str, seed: int, states: np.ndarray, success: np.ndarray,
                    clip: float) -> np.ndarray:
    """log(d / r) at each recorded ``states`` of an episode reset with ``(task, seed)`` (``env.goal_distances``),
    clipped to ±``clip``; a ``JudgeError`` naming ``episode`` where ``d <= r`` disagrees with the recorded success
    flag (the predicate would not be the simulator's)."""
    from harness.judges import JudgeError

    d, r = env.goal_distances(task, seed, states)
    inside = d <= r
    if not np.array_equal(inside, np.asarray(success, bool)):
        t = int(np.flatnonzero(inside != success)[0])
        raise JudgeError(f"episode {episode} ({task}): frame {t} has goal distance {d[t]:.4f} against "
                         f"radius {r:.4f} but success flag {bool(success[t])}; expected the distance under the "
                         "radius exactly where the simulator reports success")
    return np.clip(np.log(np.maximum(d, r * np.exp(-clip)) / r), -clip, clip)


def load_split_frames(reader: DatasetReader, refs: list[EpisodeRef], view: str, stride: int = 1, env=None,
                      clip: float = 3.0) -> SplitFrames:
    """Every frame of ``view`` of the episodes ``refs``, in order, with their labels; with ``stride`` k, every
    k-th frame of each episode and always its final one (the frame a rollout is judged on), thinned as each
    episode is read. With ``env`` (the dataset's simulator backend), also each frame's ``goal_log_ratio``."""
    frames, success, final, instructions, tasks, ratios = [], [], [], [], [], []
    for ref in refs:
        ep = reader.load_episode(ref, views=(view,))
        n = len(ep.sim_success)
        keep = np.unique(np.r_[np.arange(0, n, max(1, int(stride))), n - 1])
        frames.append(ep.frames[view][keep] if len(keep) < n else ep.frames[view])
        success.append(ep.sim_success.astype(bool)[keep])
        final.append(keep == n - 1)
        instructions += [ep.instruction] * len(keep)
        tasks += [ref.task] * len(keep)
        if env is not None:
            ratios.append(goal_log_ratios(env, ref.episode_id, ref.task, ref.seed, ep.states[keep], success[-1], clip))
    res = reader.resolution
    return SplitFrames(frames=np.concatenate(frames) if frames else np.zeros((0, res, res, 3), np.uint8),
                       success=np.concatenate(success) if success else np.zeros(0, bool),
                       final=np.concatenate(final) if final else np.zeros(0, bool),
                       instructions=instructions, tasks=tasks, episodes=len(refs),
                       goal_log_ratio=(np.concatenate(ratios) if ratios else np.zeros(0)) if env is not None else None)


def evaluate_judge(judge, reader: DatasetReader, split: str, view: str, batch_size: int = 256) -> dict:
    """``binary_summary`` of ``judge`` on every frame and on the final frames of ``split``, overall and per
    task. Episodes are read one at a time, so a large split does not have to fit in memory."""
    probs, labels, finals, tasks = [], [], [], []
    refs = sorted(reader.episodes(split=split), key=lambda r: r.episode_id)
    for ref in refs:
        part = load_split_frames(reader, [ref], view)
        for i in range(0, len(part.success), batch_size):
            sl = slice(i, i + batch_size)
            probs.append(judge.success_probability({view: part.frames[sl]}, part.instructions[sl]))
        labels.append(part.success)
        finals.append(part.final)
        tasks += part.tasks
    p = np.concatenate(probs) if probs else np.zeros(0)
    y = np.concatenate(labels) if labels else np.zeros(0, bool)
    last = np.concatenate(finals) if finals else np.zeros(0, bool)
    task = np.asarray(tasks)

    def scopes(mask: np.ndarray) -> dict:
        return {"all_frames": binary_summary(p[mask], y[mask]),
                "final_frames": binary_summary(p[mask & last], y[mask & last])}

    return {"split": split, "view": view, "episodes": len(refs), "overall": scopes(np.ones(len(p), bool)),
            "per_task": {t: scopes(task == t) for t in sorted(set(tasks))}}

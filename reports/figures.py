"""Report figures (PNG): the action-corruption plot (paper Fig. ablate_action_corruption, App. B) and one
rollout strip per model (ground truth above prediction, as the paper's qualitative figures).

A rollout file (``rollouts/<model key>/<episode_id>.npz``, listed in ``results.rollouts``) holds
``gt`` uint8 ``(K+1, H, W, 3)`` = o_0, o_Δ, ..., o_KΔ; ``pred`` uint8 ``(K+1, H, W, 3)`` = ô_0 (= o_0), ô_Δ, ...;
``chunk`` a scalar int (Δ); ``harness.results.load_rollout`` reads it. Every listed file is loaded and checked
before anything is drawn, so a missing or malformed one fails with its name and nothing half-written.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: no display on a benchmark machine

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from harness.errors import RolloutFileError  # noqa: E402
from harness.results import Rollout, RunResult  # noqa: E402
from harness.results import load_rollout as _load_rollout_file  # noqa: E402
from harness.suites.strips import VERDICT_TEXT  # noqa: E402
from reports.errors import ReportError  # noqa: E402
from reports.tables import is_random_backbone, method_label, ordered_keys, ordered_models  # noqa: E402

STRIP_FRAME_SIDE = 96  # px: frames are scaled to this height so 32² smoke frames stay legible
STRIP_MAX_FRAMES = 12  # longer rollouts show evenly spaced steps, first and last included
CORRUPTION_FIGURE = "shuffle_corruption.png"


def load_rollout(run_dir: Path, entry: dict) -> Rollout:
    """``harness.results.load_rollout``, its ``RolloutFileError`` raised as the report's ``ReportError``."""
    try:
        return _load_rollout_file(run_dir, entry)
    except RolloutFileError as e:
        raise ReportError(str(e)) from None


def load_rollouts(result: RunResult, run_dir: str | Path) -> list[Rollout]:
    return [load_rollout(Path(run_dir), entry) for entry in result.rollouts]


def strip_file_name(model_key: str) -> str:
    return f"rollouts_{re.sub(r'[^A-Za-z0-9._-]+', '_', model_key).strip('_')}.png"


def _shown_steps(n_frames: int) -> list[int]:
    if n_frames <= STRIP_MAX_FRAMES:
        return list(range(n_frames))
    return sorted({int(round(x)) for x in np.linspace(0, n_frames - 1, STRIP_MAX_FRAMES)})


def _frame_image(frame: np.ndarray) -> Image.Image:
    img = Image.fromarray(np.ascontiguousarray(frame))
    h, w = frame.shape[:2]
    size = (max(1, round(w * STRIP_FRAME_SIDE / h)), STRIP_FRAME_SIDE)
    return img.resize(size, Image.Resampling.NEAREST if h < STRIP_FRAME_SIDE else Image.Resampling.BILINEAR)


def provenance_line(result: RunResult) -> str:
    """What produced a figure: platform, profile, metric backbone, dataset and code version: every figure says what produced it."""
    pf = result.platform
    return (f"{pf.get('env', '?')} on {pf.get('machine', '?')}/{pf.get('device', '?')}, suite {result.suite}, "
            f"profile {result.profile}, backbone {result.metric_backbone}, "
            f"dataset recipe {result.dataset.get('recipe_hash', '?')}"
            + (f", content {result.dataset['content_hash']}" if result.dataset.get("content_hash") else "")
            + f", git {(result.git_hash or 'unknown')[:12]}")


def rollout_strip(title: str, rollouts: list[Rollout], footer: str = "") -> Image.Image:
    """One image: per rollout a header line, step labels, the ground-truth row above the prediction row."""
    font = ImageFont.load_default()
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    row_names = ("ground truth", "prediction")
    gutter = 12 + max(int(math.ceil(measure.textlength(t, font=font))) for t in row_names)
    line, pad = 16, 8
    sections = []
    for r in rollouts:
        steps = _shown_steps(r.gt.shape[0])
        gt = [_frame_image(r.gt[i]) for i in steps]
        pred = [_frame_image(r.pred[i]) for i in steps]
        width = gutter + sum(im.width + 2 for im in gt)
        sections.append((r, steps, gt, pred, width))
    width = max([int(math.ceil(measure.textlength(title, font=font))) + 2 * pad]
                + [s[4] + pad for s in sections])
    width = max(width, int(math.ceil(measure.textlength(footer, font=font))) + 2 * pad)
    height = line + pad + sum(2 * line + 2 * (STRIP_FRAME_SIDE + 2) + pad for _ in sections) + line
    canvas = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(canvas)
    draw.text((pad, 2), title, fill="black", font=font)
    y = line + pad
    for r, steps, gt, pred, _ in sections:
        what = [VERDICT_TEXT.get(r.verdict, r.verdict), r.task]
        draw.text((pad, y), " | ".join([f"episode {r.episode_id}", *[w for w in what if w], f"view {r.view}",
                                        f"chunk = {r.chunk} steps", r.file]), fill="black", font=font)
        x = gutter
        for i, im in zip(steps, gt):
            draw.text((x + 2, y + line), f"t={i * r.chunk}", fill=(80, 80, 80), font=font)
            x += im.width + 2
        y += 2 * line
        for name, frames in zip(row_names, (gt, pred)):
            draw.text((pad, y + STRIP_FRAME_SIDE // 2 - 6), name, fill="black", font=font)
            x = gutter
            for im in frames:
                canvas.paste(im, (x, y))
                x += im.width + 2
            y += STRIP_FRAME_SIDE + 2
        y += pad
    draw.text((pad, y), footer, fill=(80, 80, 80), font=font)
    return canvas


def write_rollout_strips(result: RunResult, rollouts: list[Rollout], out_dir: Path) -> list[Path]:
    """One PNG per model with listed rollouts, in the tables' model order (models only listed come last)."""
    order = ordered_keys(result)
    order += sorted({r.model for r in rollouts} - set(order))
    paths = []
    for key in order:
        mine = [r for r in rollouts if r.model == key]
        if not mine:
            continue
        name = method_label(result.models[key]) if key in result.models else key
        path = out_dir / strip_file_name(key)
        rollout_strip(f"{name}: ground truth (top) vs imagined rollout (bottom), suite {result.suite}",
                      mine, footer=provenance_line(result)).save(path, format="PNG")
        paths.append(path)
    return paths


def _series(model, metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, value, [lower err, upper err]) of a model's p-sweep entries with a value, sorted by p."""
    pts = sorted((m.labels["p"], m.value, m.ci_low, m.ci_high) for m in model.metrics.values()
                 if m.metric == metric and "p" in m.labels and not math.isnan(m.value))
    if not pts:
        return np.zeros(0), np.zeros(0), np.zeros((2, 0))
    p, v, lo, hi = (np.array(x, dtype=float) for x in zip(*pts))
    err = np.stack([np.nan_to_num(v - lo), np.nan_to_num(hi - v)]).clip(min=0)
    return p, v, err


def write_corruption_figure(result: RunResult, out_dir: Path) -> Path | None:
    """ΔLPIPS vs p (left) and, where any model has a progress output, Pearson r vs p (right)."""
    models = ordered_models(result)
    panels = [(metric, label) for metric, label in
              (("delta_lpips", "ΔLPIPS (lower is better)"), ("pearson_r", "Pearson r, real vs imagined success"))
              if any(len(_series(m, metric)[0]) for m in models)]
    if not panels or panels[0][0] != "delta_lpips":
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), dpi=100, squeeze=False)
    for ax, (metric, label) in zip(axes[0], panels):
        for m in models:
            p, v, err = _series(m, metric)
            if len(p):
                ax.errorbar(p, v, yerr=err, marker="o", capsize=3, label=method_label(m),
                            linestyle="--" if m.adapter in ("oracle", "copy-last") else "-")
        ax.set_xlabel("swap probability p")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Action corruption tests (cf. paper Fig. ablate_action_corruption); error bars: 95% interval",
                 fontsize=10)
    foot = provenance_line(result)
    if is_random_backbone(result):
        foot += " | WARNING: random LPIPS backbone, not comparable with the paper"
    fig.text(0.01, 0.01, foot, fontsize=7, color="darkred" if is_random_backbone(result) else "gray")
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    path = out_dir / CORRUPTION_FIGURE
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
    return path

"""Rollout videos: per strip episode, the ground truth beside every model's imagined rollout, labelled.

``write_rollout_videos(run_dir, result)`` writes ``<run_dir>/videos/<rollout>.webm`` from the rollout files
results.json lists (``rollouts/<model>/<rollout>.npz``, the same files as the strips) and returns each
rollout's video path; the runner (``harness.runner``) writes them at the end of a run and records each in the
rollouts entries (``"video"``) of results.json, which report.html embeds.

Format: WebM with VP8, written by opencv's FFmpeg backend. Of what the opencv-python(-headless) pip wheel can
write, VP8/VP9 WebM are what Chromium plays: the wheel's FFmpeg has no H.264 encoder (``avc1`` fails to open),
and MPEG-4 Part 2 (``mp4v``) is written but Chromium refuses it (measured with cv2 4.11.0 and Chromium 156).
One frame per chunk (o_0, o_Δ, ...) at ``FPS``; small frames are scaled up by a whole factor (nearest), so the
32² smoke frames stay legible.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from harness.errors import HarnessError
from harness.results import Rollout, RunResult, load_rollout, ordered_keys
from harness.suites.strips import VERDICT_TEXT

VIDEO_DIR = "videos"  # <run_dir>/videos/
FOURCC = "VP80"
SUFFIX = ".webm"
FPS = 4.0  # frames (chunks) per second: a 25-chunk smoke rollout plays for about 6 s
MIN_SIDE = 128  # px: frames smaller than this are scaled up by a whole factor
GROUND_TRUTH = "ground truth"


class VideoError(HarnessError):
    """A rollout video that cannot be written (no VP8 encoder in this opencv build, or an unwritable file)."""


def video_file_name(rollout: str) -> str:
    """``expert/reach-v3/0000`` -> ``expert__reach-v3__0000.webm`` (the rollout files' naming)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", rollout.replace("/", "__")).strip("_") + SUFFIX


def _scaled(frame: np.ndarray, factor: int) -> Image.Image:
    img = Image.fromarray(np.ascontiguousarray(frame))
    if factor == 1:
        return img
    return img.resize((img.width * factor, img.height * factor), Image.Resampling.NEAREST)


def compose_frames(title: str, columns: list[tuple[str, np.ndarray]], chunk: int) -> list[np.ndarray]:
    """One RGB uint8 canvas per time step: a title line, then one labelled column per ``(label, frames)``.

    ``frames`` uint8 ``(K+1, H, W, 3)`` each; a column shorter than the longest holds its last frame. Width and
    height are even (VP8 needs it for its 4:2:0 chroma planes).
    """
    if not columns:
        raise VideoError(f"video {title!r}: no columns to show")
    h, w = columns[0][1].shape[1:3]
    factor = max(1, math.ceil(MIN_SIDE / h))
    font = ImageFont.load_default()
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    pad, line = 6, 16
    col_w = [max(w * factor, int(math.ceil(measure.textlength(label, font=font)))) + 2 * pad for label, _ in columns]
    width = max(sum(col_w), int(math.ceil(measure.textlength(title, font=font))) + 2 * pad)
    height = 2 * line + pad + h * factor + line + pad
    width, height = width + width % 2, height + height % 2
    steps = max(len(frames) for _, frames in columns)
    out = []
    for t in range(steps):
        canvas = Image.new("RGB", (width, height), "white")
        draw = ImageDraw.Draw(canvas)
        draw.text((pad, 2), title, fill="black", font=font)
        x = 0
        for (label, frames), cw in zip(columns, col_w):
            draw.text((x + pad, line + 2), label, fill="black", font=font)
            canvas.paste(_scaled(frames[min(t, len(frames) - 1)], factor), (x + (cw - w * factor) // 2, 2 * line + pad))
            x += cw
        draw.text((pad, 2 * line + pad + h * factor + 2), f"t = {t * chunk} steps (frame {t + 1}/{steps})",
                  fill=(80, 80, 80), font=font)
        out.append(np.asarray(canvas))
    return out


@contextlib.contextmanager
def _quiet_stderr():
    """opencv's FFmpeg backend prints "tag 'VP80' is not supported with ... WebM" (C stdio) for every WebM it
    opens, then writes VP8 as asked: a harmless line that reads like an error. Failures show as isOpened()."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def write_video(path: Path, frames: list[np.ndarray], fps: float = FPS) -> Path:
    """Write RGB uint8 ``frames`` (all one size) to ``path`` as VP8 WebM, atomically (a temp file renamed)."""
    import cv2

    if not frames:
        raise VideoError(f"video {path}: no frames to write")
    h, w = frames[0].shape[:2]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + SUFFIX)
    with _quiet_stderr():
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*FOURCC), fps, (w, h))
    try:
        if not writer.isOpened():
            raise VideoError(f"video {path}: opencv {cv2.__version__} cannot write {FOURCC} into WebM here (its "
                             "FFmpeg backend lacks the VP8 encoder?); expected the opencv-python-headless pip wheel")
        for f in frames:
            if f.shape != (h, w, 3) or f.dtype != np.uint8:
                raise VideoError(f"video {path}: frame {f.dtype} {f.shape}; expected uint8 {(h, w, 3)}")
            writer.write(np.ascontiguousarray(f[..., ::-1]))  # opencv takes BGR
    finally:
        writer.release()
    if not tmp.is_file() or tmp.stat().st_size == 0:
        raise VideoError(f"video {path}: opencv wrote no data ({FOURCC} WebM)")
    tmp.replace(path)
    return path


def column_label(result: RunResult, key: str) -> str:
    """A model's column label in the videos (and their captions in the report): its display name."""
    model = result.models.get(key)
    return model.display_name if model is not None else key


def video_title(entry: dict, rollout: Rollout) -> str:
    """The line above a video: episode, task, verdict, view and chunk."""
    verdict = entry.get("verdict")
    return " | ".join(p for p in (f"episode {entry.get('episode_id', rollout.episode_id)}", entry.get("task"),
                                  VERDICT_TEXT.get(verdict, verdict), f"view {rollout.view}",
                                  f"chunk = {rollout.chunk} steps") if p)


def write_rollout_videos(run_dir: str | Path, result: RunResult) -> dict[str, str]:
    """One video per rollout listed in ``result.rollouts`` (ground truth, then each model in the tables' order);
    returns rollout key -> video path relative to ``run_dir``. Raises ``RolloutFileError`` for a bad rollout
    file and ``VideoError`` when the video cannot be written."""
    run_dir = Path(run_dir)
    by_rollout: dict[str, list[dict]] = {}
    for entry in result.rollouts:
        by_rollout.setdefault(str(entry.get("rollout", entry.get("episode_id", ""))), []).append(entry)
    order = {k: i for i, k in enumerate(ordered_keys(result))}
    out: dict[str, str] = {}
    for rollout, entries in by_rollout.items():
        entries = sorted(entries, key=lambda e: order.get(e["model"], len(order)))
        loaded = [load_rollout(run_dir, e) for e in entries]
        gt = max((r.gt for r in loaded), key=len)  # the same real frames in every model's file, as far as each goes
        sizes = {r.gt.shape[1:] for r in loaded}
        if len(sizes) != 1:
            raise VideoError(f"rollout {rollout}: the models' files have frames of sizes {sorted(sizes)}; expected one")
        title = video_title(entries[0], loaded[0])
        columns = [(GROUND_TRUTH, gt)] + [(column_label(result, r.model), r.pred) for r in loaded]
        rel = f"{VIDEO_DIR}/{video_file_name(rollout)}"
        write_video(run_dir / rel, compose_frames(title, columns, loaded[0].chunk))
        out[rollout] = rel
    return out


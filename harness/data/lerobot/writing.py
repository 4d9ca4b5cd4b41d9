"""``export_lerobot``: any harness dataset as a LeRobot v3.0 dataset (``harness.data.lerobot.spec`` has the
layout; ``harness.data.lerobot.reading`` the mapping it inverts).

It writes the v3.0 layout: every view as ``observation.images.<view>`` video (one mp4 per view,
episodes one after the other, ``from_timestamp``/``to_timestamp`` in the episodes metadata), ``action``,
``observation.state`` (the proprio, float64 so that it round-trips exactly), ``next.success`` and ``next.done``
(LeRobot's gym-style names: row ``t`` says whether the task is done after action ``t``), ``harness.progress``
(the harness's labels), ``task_index`` with ``meta/tasks.parquet`` (the instruction is the task string),
``meta/stats.json``, and ``meta/info.json`` with features, shapes, fps and ``codebase_version`` "v3.0". A harness
episode has one frame more than actions; LeRobot needs an action on every row, so the final row repeats the last
action (and the import drops it again). Episodes are ordered train, val, test (``info.json``'s ``splits`` gives
the ranges); the harness episode id, task and split are kept as extra episode-metadata columns. Codecs:
``"h264"`` (libx264, yuv420p: lossy, plays everywhere), ``"av1"`` (libsvtav1, yuv420p: LeRobot's default codec,
lossy) and ``"ffv1"`` (lossless RGB, so that an export -> import round trip gives the frames back exactly).
"""

from __future__ import annotations

import json
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from harness.data import layout
from harness.errors import ConfigError
from harness.data.lerobot.spec import (ACTION_KEY, CHUNKS_SIZE, DATA_FILE_SIZE_IN_MB, IMAGES_PREFIX, INFO_PATH,
                                       PROGRESS_COLUMN, STATE_KEY, V3, V3_DATA_PATH, V3_EPISODES_PATH, V3_TASKS_PATH,
                                       V3_VIDEO_PATH, VIDEO_FILE_SIZE_IN_MB, prepare_out)

#: fps written by export_lerobot when the dataset has none of its own: harness datasets record no control rate;
#: 20 Hz is LIBERO's and ManiSkill's control rate and that of most LeRobot simulation datasets
DEFAULT_EXPORT_FPS = 20
#: export codecs: PyAV encoder, pixel format, options. GOP 2 as LeRobot's encoder defaults (fast random access);
#: H.264 at CRF 18 is visually lossless; FFV1 is lossless (bgr0: its RGB format)
CODECS = {
    "h264": ("libx264", "yuv420p", {"crf": "18", "g": "2", "preset": "medium"}),
    "av1": ("libsvtav1", "yuv420p", {"crf": "30", "g": "2", "preset": "8"}),
    "ffv1": ("ffv1", "bgr0", {"g": "1"}),
}


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    """The next (chunk, file) index pair: CHUNKS_SIZE files per chunk directory, as LeRobot numbers them."""
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


class _VideoWriter:
    """One view's videos: episodes appended one after the other into a file, a new file past the size limit."""

    def __init__(self, root: Path, key: str, codec: str, fps: int, resolution: int) -> None:
        self.root, self.key, self.fps, self.resolution = root, key, fps, resolution
        self.encoder, self.pix_fmt, self.options = CODECS[codec]
        self.chunk, self.file = 0, 0
        self._container = None

    def _open(self) -> None:
        import av

        path = self.root / V3_VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk, file_index=self.file)
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.encoder == "libsvtav1":  # SVT-AV1 prints a banner of ~25 lines per file unless told errors only
            os.environ.setdefault("SVT_LOG", "1")
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(self.encoder, rate=self.fps, options=dict(self.options))
        self._stream.width = self._stream.height = self.resolution
        self._stream.pix_fmt = self.pix_fmt
        self._frames = 0  # frames in the open file
        self._bytes = 0

    def _mux(self, packets) -> None:
        for packet in packets:
            self._bytes += packet.size
            self._container.mux(packet)

    def append(self, frames: np.ndarray) -> dict:
        """Encode one episode's frames (N, H, W, 3); return its episode-metadata columns."""
        import av

        if self._container is not None and self._bytes >= VIDEO_FILE_SIZE_IN_MB * (1 << 20):
            self.close()
            self.chunk, self.file = _next_file(self.chunk, self.file)
        if self._container is None:
            self._open()
        start = self._frames
        for image in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts, frame.time_base = self._frames, Fraction(1, self.fps)
            self._mux(self._stream.encode(frame))
            self._frames += 1
        prefix = f"videos/{self.key}/"
        return {prefix + "chunk_index": self.chunk, prefix + "file_index": self.file,
                prefix + "from_timestamp": start / self.fps, prefix + "to_timestamp": self._frames / self.fps}

    def close(self) -> None:
        if self._container is not None:
            self._mux(self._stream.encode())  # flush the encoder's delayed frames
            self._container.close()
            self._container = None


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-feature statistics of a (rows, ...) array: min, max, mean, std over rows, and the count."""
    values = values.astype(np.float64)
    return {"min": values.min(0).tolist(), "max": values.max(0).tolist(), "mean": values.mean(0).tolist(),
            "std": values.std(0).tolist(), "count": [int(len(values))]}


class _ImageStats:
    """Per-channel statistics of a view's frames in [0, 1], shaped (3, 1, 1) as LeRobot stores image stats."""

    def __init__(self) -> None:
        self.n, self.pixels, self.sum, self.sq = 0, 0, np.zeros(3), np.zeros(3)
        self.lo, self.hi = np.full(3, np.inf), np.full(3, -np.inf)

    def add(self, frames: np.ndarray) -> None:
        x = frames.reshape(-1, 3).astype(np.float64) / 255.0
        self.n += len(frames)
        self.sum += x.sum(0)
        self.sq += (x * x).sum(0)
        self.lo, self.hi = np.minimum(self.lo, x.min(0)), np.maximum(self.hi, x.max(0))
        self.pixels += len(x)

    def to_json(self) -> dict:
        mean = self.sum / self.pixels
        std = np.sqrt(np.maximum(self.sq / self.pixels - mean * mean, 0))
        shape = lambda v: [[[float(c)]] for c in v]  # noqa: E731
        return {"min": shape(self.lo), "max": shape(self.hi), "mean": shape(mean), "std": shape(std),
                "count": [self.n]}


def export_lerobot(dataset_dir, out, *, codec: str = "h264", fps: int | None = None, say=print,
                   overwrite: bool = False) -> Path:
    """Write the harness dataset ``dataset_dir`` as a LeRobot v3.0 dataset in ``out``; return ``out``.

    ``codec``: "h264" (libx264, lossy), "av1" (libsvtav1, lossy) or "ffv1" (lossless). ``fps``: the frame rate
    stated in the dataset (default: the source's, for an imported dataset, else ``DEFAULT_EXPORT_FPS``).
    ``overwrite``: replace a LeRobot dataset already in ``out``.
    """
    import av
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from harness.data.reader import DatasetReader

    if codec not in CODECS:
        raise ConfigError(f"codec {codec!r}: expected one of {', '.join(CODECS)}")
    encoder, pix_fmt, _ = CODECS[codec]
    try:
        av.codec.Codec(encoder, "w")
    except (av.error.FFmpegError, ValueError):
        raise ConfigError(f"codec {codec!r}: this PyAV's FFmpeg has no {encoder} encoder") from None
    reader = DatasetReader(dataset_dir, verify=True)
    res = reader.resolution
    if pix_fmt == "yuv420p" and res % 2:
        raise ConfigError(f"codec {codec!r} stores colour at half resolution and needs an even frame size; the "
                          f"dataset's is {res} (use codec 'ffv1')")
    if fps is None:
        source = reader.config.get("source") or {}
        fps = source.get("fps") or DEFAULT_EXPORT_FPS
    if float(fps) != int(fps) or int(fps) < 1:
        raise ConfigError(f"fps must be a positive whole number (LeRobot stores an integer rate), got {fps!r}")
    fps = int(fps)
    out = Path(out)
    prepare_out(out, ("meta", "data", "videos"), overwrite, "a LeRobot dataset")

    refs = sorted(reader.episodes(), key=lambda r: (layout.SPLITS.index(r.split), r.episode_id))
    instructions: dict[str, int] = {}  # task string -> task_index
    videos = {view: _VideoWriter(out, IMAGES_PREFIX + view, codec, fps, res) for view in reader.views}
    image_stats = {view: _ImageStats() for view in reader.views}
    columns: dict[str, list] = {k: [] for k in ("index", "episode_index", "frame_index", "timestamp", "task_index",
                                                "action", "observation.state", "next.success", "next.done",
                                                PROGRESS_COLUMN)}
    episode_rows, action_dim, proprio_dim, total = [], None, None, 0
    try:
        for n, ref in enumerate(refs):
            ep = reader.load_episode(ref)
            rows = ref.length + 1
            action_dim, proprio_dim = ep.actions.shape[1], ep.proprio.shape[1]
            task_index = instructions.setdefault(ep.instruction, len(instructions))
            # LeRobot wants an action on every row; the final frame has none in the harness: the last one repeated
            actions = np.concatenate([ep.actions, ep.actions[-1:]]) if ref.length else np.zeros((1, action_dim))
            # next.success row t: done after action t, i.e. the flag of frame t + 1; the final row keeps the verdict
            after = np.concatenate([ep.sim_success[1:], ep.sim_success[-1:]])
            columns["index"].append(np.arange(total, total + rows))
            columns["episode_index"].append(np.full(rows, n))
            columns["frame_index"].append(np.arange(rows))
            columns["timestamp"].append((np.arange(rows) / fps).astype(np.float32))
            columns["task_index"].append(np.full(rows, task_index))
            columns["action"].append(actions.astype(np.float32))
            columns["observation.state"].append(ep.proprio.astype(np.float64))
            columns["next.success"].append(after.astype(bool))
            columns["next.done"].append(np.arange(rows) == rows - 1)
            columns[PROGRESS_COLUMN].append(ep.progress.astype(np.float32))
            meta = {"episode_index": n, "tasks": [ep.instruction], "length": rows,
                    "data/chunk_index": 0, "data/file_index": 0,
                    "dataset_from_index": total, "dataset_to_index": total + rows}
            for view in reader.views:
                meta.update(videos[view].append(ep.frames[view]))
                image_stats[view].add(ep.frames[view])
            meta.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                         "harness/episode_id": ref.episode_id, "harness/task": ref.task, "harness/split": ref.split})
            episode_rows.append(meta)
            total += rows
    finally:
        for writer in videos.values():
            writer.close()
        reader.close()

    def stacked(name):
        return np.concatenate(columns[name])

    def vectors(values: np.ndarray, type_):
        return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=type_), values.shape[1])

    arrays = {name: pa.array(stacked(name), type=pa.int64())
              for name in ("index", "episode_index", "frame_index", "task_index")}
    arrays["timestamp"] = pa.array(stacked("timestamp"), type=pa.float32())
    arrays["action"] = vectors(stacked("action"), pa.float32())
    if proprio_dim:
        arrays["observation.state"] = vectors(stacked("observation.state"), pa.float64())
    arrays["next.success"] = pa.array(stacked("next.success"), type=pa.bool_())
    arrays["next.done"] = pa.array(stacked("next.done"), type=pa.bool_())
    arrays[PROGRESS_COLUMN] = pa.array(stacked(PROGRESS_COLUMN), type=pa.float32())
    data_path = out / V3_DATA_PATH.format(chunk_index=0, file_index=0)
    data_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(arrays), data_path, compression="snappy")

    episodes_path = out / V3_EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(episode_rows).to_parquet(episodes_path, index=False)
    tasks = pd.DataFrame({"task_index": list(instructions.values())},
                         index=pd.Index(list(instructions), name="task"))
    tasks.to_parquet(out / V3_TASKS_PATH)

    def scalar(dtype):
        return {"dtype": dtype, "shape": [1], "names": None}

    features = {}
    for view in reader.views:
        features[IMAGES_PREFIX + view] = {
            "dtype": "video", "shape": [res, res, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": res, "video.width": res, "video.codec": codec,
                     "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": fps,
                     "video.channels": 3, "has_audio": False}}
    features[ACTION_KEY] = {"dtype": "float32", "shape": [action_dim], "names": None}
    if proprio_dim:
        features[STATE_KEY] = {"dtype": "float64", "shape": [proprio_dim], "names": None}
    features.update({"next.success": scalar("bool"), "next.done": scalar("bool"),
                     PROGRESS_COLUMN: scalar("float32"), "timestamp": scalar("float32"),
                     "frame_index": scalar("int64"), "episode_index": scalar("int64"), "index": scalar("int64"),
                     "task_index": scalar("int64")})
    for key, feature in features.items():
        if feature["dtype"] != "video":
            feature["fps"] = fps
    bounds = {}
    for split in layout.SPLITS:
        members = [k for k, r in enumerate(refs) if r.split == split]
        if members:
            bounds[split] = f"{members[0]}:{members[-1] + 1}"
    info = {
        "codebase_version": V3, "robot_type": reader.config.get("source", {}).get("robot_type")
        or reader.config["env"],
        "total_episodes": len(refs), "total_frames": total, "total_tasks": len(instructions),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_IN_MB, "fps": fps, "splits": bounds,
        "data_path": V3_DATA_PATH, "video_path": V3_VIDEO_PATH, "features": features,
    }
    (out / INFO_PATH).write_text(json.dumps(info, indent=4))
    stats = {"action": _stats(stacked("action"))}
    if proprio_dim:
        stats[STATE_KEY] = _stats(stacked("observation.state"))
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index", PROGRESS_COLUMN,
                 "next.success", "next.done"):
        stats[name] = _stats(stacked(name).reshape(-1, 1))
    for view, s in image_stats.items():
        stats[IMAGES_PREFIX + view] = s.to_json()
    (out / "meta/stats.json").write_text(json.dumps(stats, indent=1))
    say(f"exported {len(refs)} episodes ({total} frames, {len(instructions)} tasks, views "
        f"{', '.join(reader.views)}, {codec} at {fps} fps) of {Path(dataset_dir)} to {out} (LeRobot {V3})")
    return out

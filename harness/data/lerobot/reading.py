"""``import_lerobot``: a harness dataset of a local LeRobotDataset directory, without the ``lerobot`` package:
parquet is read with pyarrow/pandas, camera videos are decoded with PyAV (FFmpeg).

The two LeRobot layouts read (as LeRobot's own ``datasets`` code writes them):

- **v3.0** -- ``meta/info.json`` (fps, features, ``data_path``/``video_path`` templates), ``meta/tasks.parquet``
  (task string -> ``task_index``), ``meta/episodes/chunk-*/file-*.parquet`` (one row per episode: ``length``,
  ``data/chunk_index``/``data/file_index``, and per camera ``videos/<key>/chunk_index``, ``file_index``,
  ``from_timestamp``, ``to_timestamp``), ``data/chunk-*/file-*.parquet`` (one row per frame, many episodes per
  file), ``videos/<key>/chunk-*/file-*.mp4`` (many episodes per file, one after the other: a frame of episode
  ``e`` at its ``timestamp`` is the video frame at ``from_timestamp(e) + timestamp``).
- **v2.0/v2.1** -- ``meta/info.json``, ``meta/tasks.jsonl``, ``meta/episodes.jsonl``, one parquet file and one
  video per episode (``data/chunk-XXX/episode_XXXXXX.parquet``, ``videos/chunk-XXX/<key>/episode_XXXXXX.mp4``,
  chunk = episode index // ``chunks_size``), each video starting at time 0.

The mapping onto the harness's episode (``harness.data.episode``: T actions, T + 1 frames):

- **frames**: every camera feature (``dtype`` "video", or "image" stored as PNG/JPEG bytes in the parquet) is a
  view: ``observation.images.<name>`` -> ``<name>`` (any other ``observation.<name>`` -> ``<name>``), or as the
  ``cameras`` mapping says. Depth maps are left out (harness views are RGB). Each frame is decoded at the video
  time of its row, center-cropped to a square and resized to ``resolution`` (area averaging when shrinking), so
  every view has the harness's square uint8 frames whatever the camera's aspect ratio.
- **actions**: ``action``. LeRobot row ``t`` holds frame ``t`` and the action taken at it, so an episode of N rows
  has N frames and N actions, the last of which has no recorded result. That last action is dropped: T = N - 1
  actions, N = T + 1 frames, frame ``t`` before action ``t``, as the harness records.
- **proprio**: ``observation.state`` (float64; an empty (T + 1, 0) array when the dataset has none).
- **states**: always an empty (T + 1, 0) array: recorded data has no simulator state, and nothing in the harness
  that reads states (exact replay, the oracle) can run without a simulator anyway (``harness.envs.recorded``).
- **task and instruction**: the episode's task string (its first frame's ``task_index`` in the tasks table) is
  the instruction, verbatim; the harness task name is that string made a file-name-safe slug (``pick-up-the-cube``)
  because task names become shard file names and episode ids (``<task>/<index>``). The mapping is in the config.
- **episode index and seed**: the LeRobot ``episode_index`` (recorded data has no seed; this keeps every harness
  episode traceable to its source episode). The policy is ``"recorded"``.
- **success**: a dataset column when there is one (``next.success``, ``success``, ``episode_success``,
  ``is_success``, then any column named like ``*success``); the episode's success is its value at the final row.
  A ``next.*`` column is LeRobot's "after this row's action": its row ``t`` is the flag of frame ``t + 1``, so
  the per-frame flags are shifted by one (frame 0 is taken as not successful) and the final frame takes the final
  row's value. Without such a column, ``success_csv`` (columns ``episode_index,success``) gives each episode's
  verdict (flags false before the final frame); a given CSV takes precedence over a column. With neither, the
  import is refused: the harness's evaluation sets (D_succ / D_fail) are defined by success.
- **progress**: recorded data has no milestone labels, and none are invented from the pictures. A
  ``harness.progress`` column (what ``export_lerobot`` writes) is used when it agrees with the successes;
  otherwise the labels are a proxy recorded as ``progress_source`` in the manifest: the time fraction ``t / T``
  for a successful episode and 0 throughout a failed one, so that ``success == (progress[-1] == 1.0)`` holds as
  the harness defines it (``harness.data.episode``), and no failed episode looks like partial progress.
- **splits**: within each task a seeded shuffle of its episodes, dealt test first, then val, then train
  (``max(1, round(n * test_fraction))`` test episodes when the task has two or more; at least one train episode
  kept). The shuffled order starts with one success and one failure where the task has both, so a test split of
  two or more holds both (D_succ and D_fail). Tasks with a single episode are dealt together as one group, so a
  dataset with one instruction per episode still gets a test split.

The result is an ordinary harness dataset (``harness.data.shards.write_shard`` HDF5 shards with sidecars, then the
manifest, written by ``harness.data.generate.build_manifest``, with its content hash) whose ``config["env"]`` is
``harness.envs.recorded.RECORDED_ENV``: every suite that needs no simulator runs on it. The config also records the
source (path, LeRobot version, fps, robot type, camera -> view mapping, resize, a fingerprint of the files read),
``action_kind``, ``success_source`` and ``progress_source``. The recipe hash is taken over that config without
the machine-local path, so the same source imported the same way has the same recipe on every machine.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.data import layout
from harness.errors import ConfigError, DatasetError
from harness.data.lerobot.spec import (ACTION_KEY, CHUNKS_SIZE, IMAGES_PREFIX, INFO_PATH, PROGRESS_COLUMN, STATE_KEY,
                                       V2, V2_EPISODES_PATH, V2_TASKS_PATH, V3, V3_DATA_PATH, V3_EPISODES_DIR,
                                       V3_TASKS_PATH, V3_VIDEO_PATH, prepare_out)

#: the success columns looked for, in this order; after them any column whose last name part ends in "success"
SUCCESS_COLUMNS = ("next.success", "success", "episode_success", "is_success", "next.is_success")
PROGRESS_PROXY = ("time fraction t/T of successful episodes, 0 throughout failed ones (recorded data has no "
                  "milestone labels)")
ACTION_KINDS = ("delta", "absolute")
RECORDED_POLICY = "recorded"
#: bumped whenever the same source and options would import to other data; part of the recipe hash
IMPORT_VERSION = 1
#: episodes per harness shard file, and the frame bytes held in memory before shards are written early
SHARD_EPISODES = 32
BUFFER_BYTES = 256 << 20
#: a row's frame is the decoded video frame nearest its time, which must be within this share of a frame period
#: (LeRobot itself allows 1e-4 s; 0.4 periods accepts encoders' timestamp rounding and still cannot pick a
#: neighbouring frame)
FRAME_TOLERANCE_PERIODS = 0.4


@dataclass
class _SourceEpisode:
    """Where one LeRobot episode lies, and (after the first pass) what its parquet rows say."""

    index: int
    length: int  # rows (frames) per the episode metadata
    data_file: Path
    videos: dict[str, tuple[Path, float]]  # camera key -> (mp4 file, from_timestamp of the episode in it)
    task: str = ""  # harness task name (slug)
    instruction: str = ""
    timestamps: np.ndarray | None = None  # (N,) seconds from the episode's start
    actions: np.ndarray | None = None  # (N - 1, A) float32
    proprio: np.ndarray | None = None  # (N, P) float64
    sim_success: np.ndarray | None = None  # (N,) bool
    progress_column: np.ndarray | None = None  # (N,) float32, when the dataset has harness.progress
    split: str = "train"


@dataclass
class _Source:
    root: Path
    version: str
    info: dict
    fps: float
    cameras: dict[str, str]  # camera feature key -> harness view name
    tasks: dict[int, str]  # task_index -> task string
    episodes: list[_SourceEpisode]
    notes: list[str] = field(default_factory=list)


def _load_json(path: Path, what: str):
    if not path.exists():
        raise DatasetError(f"{path}: missing ({what})")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e}); expected {what}") from None


def _load_jsonl(path: Path, what: str) -> list[dict]:
    if not path.exists():
        raise DatasetError(f"{path}: missing ({what})")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise DatasetError(f"{path}:{n}: not valid JSON ({e}); expected {what}") from None
    return rows


def _view_name(key: str) -> str:
    """``observation.images.wrist`` -> ``wrist``; any other ``observation.x`` -> ``x``; unsafe characters -> _."""
    name = key[len(IMAGES_PREFIX):] if key.startswith(IMAGES_PREFIX) else key.removeprefix("observation.")
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_") or "view"


def _is_depth(feature: dict) -> bool:
    info = feature.get("info") or {}
    video_info = feature.get("video_info") or {}
    return bool(info.get("is_depth_map") or info.get("video.is_depth_map") or video_info.get("video.is_depth_map"))


def _task_slug(text: str, limit: int = 48) -> str:
    slug = re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")
    if len(slug) > limit:  # long instructions: a readable prefix and a digest of the whole, still unique
        slug = slug[:limit].rstrip("-") + "-" + hashlib.sha256(text.encode()).hexdigest()[:6]
    return slug or "task"


def _select_cameras(info_path: Path, features: dict, cameras) -> tuple[dict[str, str], list[str]]:
    """The camera features to import and their view names; notes on what was left out."""
    visual = {k: f for k, f in features.items() if f.get("dtype") in ("video", "image")}
    notes = []
    if cameras is None:
        depth = [k for k, f in visual.items() if _is_depth(f)]
        if depth:
            notes.append(f"depth features left out (harness views are RGB): {', '.join(depth)}")
        chosen = {k: _view_name(k) for k in visual if k not in depth}
    else:
        chosen = dict(cameras) if isinstance(cameras, dict) else {k: _view_name(k) for k in cameras}
        for key, view in chosen.items():
            if key not in visual:
                raise ConfigError(f"{info_path}: camera {key!r} is not a video or image feature of this dataset; it "
                                  f"has {', '.join(sorted(visual)) or 'none'}")
            if _is_depth(visual[key]):
                raise ConfigError(f"{info_path}: camera {key!r} is a depth map; harness views are RGB images")
            if not isinstance(view, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", view):
                raise ConfigError(f"cameras: view name {view!r} for {key!r} must be letters, digits, '_' or '-'")
    if not chosen:
        raise DatasetError(f"{info_path}: no video or image feature to import (features: {', '.join(features)}); "
                           "the harness needs at least one camera view")
    views = list(chosen.values())
    dupes = sorted({v for v in views if views.count(v) > 1})
    if dupes:
        raise ConfigError(f"{info_path}: cameras {', '.join(k for k, v in chosen.items() if v in dupes)} would all "
                          f"be view {dupes[0]!r}; name the views with the cameras mapping")
    return chosen, notes


def _read_v3_meta(root: Path, info: dict, cameras: dict[str, str]) -> tuple[dict[int, str], list[_SourceEpisode]]:
    import pandas as pd
    import pyarrow.parquet as pq

    tasks_path = root / V3_TASKS_PATH
    if not tasks_path.exists():
        raise DatasetError(f"{tasks_path}: missing (the v3.0 tasks table: task string -> task_index)")
    df = pd.read_parquet(tasks_path)
    if "task_index" not in df.columns:
        raise DatasetError(f"{tasks_path}: no task_index column (columns: {', '.join(df.columns)})")
    texts = df["task"] if "task" in df.columns else df.index  # LeRobot writes the task strings as the index
    tasks = {int(i): str(t) for i, t in zip(df["task_index"], texts)}

    files = sorted((root / V3_EPISODES_DIR).glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(f"{root / V3_EPISODES_DIR}: no chunk-*/file-*.parquet episode metadata files")
    video_columns = [f"videos/{k}/{c}" for k, f in cameras.items() if info["features"][k]["dtype"] == "video"
                     for c in ("chunk_index", "file_index", "from_timestamp")]
    required = ["episode_index", "length", "data/chunk_index", "data/file_index", *video_columns]
    data_template = info.get("data_path") or V3_DATA_PATH
    video_template = info.get("video_path") or V3_VIDEO_PATH
    episodes = []
    for path in files:
        names = pq.read_schema(path).names
        missing = [c for c in required if c not in names]
        if missing:
            raise DatasetError(f"{path}: episode metadata lacks column(s) {', '.join(missing)}")
        table = pq.read_table(path, columns=required).to_pydict()
        for row in range(len(table["episode_index"])):
            chunk, file = int(table["data/chunk_index"][row]), int(table["data/file_index"][row])
            videos = {}
            for key in cameras:
                if info["features"][key]["dtype"] != "video":
                    continue
                column = f"videos/{key}/"
                path = video_template.format(video_key=key, chunk_index=int(table[column + "chunk_index"][row]),
                                             file_index=int(table[column + "file_index"][row]))
                videos[key] = (root / path, float(table[column + "from_timestamp"][row]))
            episodes.append(_SourceEpisode(
                index=int(table["episode_index"][row]), length=int(table["length"][row]),
                data_file=root / data_template.format(chunk_index=chunk, file_index=file), videos=videos))
    return tasks, episodes


def _read_v2_meta(root: Path, info: dict, cameras: dict[str, str]) -> tuple[dict[int, str], list[_SourceEpisode]]:
    tasks = {}
    for row in _load_jsonl(root / V2_TASKS_PATH, "one {\"task_index\", \"task\"} object a line"):
        if "task_index" not in row or "task" not in row:
            raise DatasetError(f"{root / V2_TASKS_PATH}: a line lacks task_index or task: {row}")
        tasks[int(row["task_index"])] = str(row["task"])
    chunks_size = int(info.get("chunks_size") or CHUNKS_SIZE)
    data_template, video_template = info.get("data_path"), info.get("video_path")
    if not data_template:
        raise DatasetError(f"{root / INFO_PATH}: no data_path template")
    episodes = []
    for row in _load_jsonl(root / V2_EPISODES_PATH, "one {\"episode_index\", \"tasks\", \"length\"} object a line"):
        if "episode_index" not in row or "length" not in row:
            raise DatasetError(f"{root / V2_EPISODES_PATH}: a line lacks episode_index or length: {row}")
        ep = int(row["episode_index"])
        where = dict(episode_chunk=ep // chunks_size, episode_index=ep)
        videos = {}
        for key in cameras:
            if info["features"][key]["dtype"] == "video":
                if not video_template:
                    raise DatasetError(f"{root / INFO_PATH}: {key} is a video feature but there is no video_path")
                videos[key] = (root / video_template.format(video_key=key, **where), 0.0)
        episodes.append(_SourceEpisode(index=ep, length=int(row["length"]),
                                       data_file=root / data_template.format(**where), videos=videos))
    return tasks, episodes


def _read_source(src, cameras) -> _Source:
    root = Path(src)
    if not root.is_dir():
        hint = (" (a Hugging Face repo id? download it first, e.g. `hf download --repo-type dataset "
                f"{src} --local-dir DIR`, and import DIR)") if re.fullmatch(r"[\w.-]+/[\w.-]+", str(src)) else ""
        raise DatasetError(f"{root}: not a directory; expected a local LeRobot dataset (meta/, data/, videos/){hint}")
    info_path = root / INFO_PATH
    info = _load_json(info_path, "the LeRobot dataset's info: codebase_version, fps, features")
    version = info.get("codebase_version")
    if version != V3 and version not in V2:
        raise DatasetError(f"{info_path}: codebase_version {version!r}; expected {V3} or {' / '.join(V2)} "
                           "(convert older datasets with LeRobot's conversion scripts first)")
    for key in ("fps", "features"):
        if key not in info:
            raise DatasetError(f"{info_path}: missing key {key!r}")
    if ACTION_KEY not in info["features"]:
        raise DatasetError(f"{info_path}: no {ACTION_KEY!r} feature (features: {', '.join(info['features'])}); "
                           "a world model needs the actions")
    chosen, notes = _select_cameras(info_path, info["features"], cameras)
    tasks, episodes = (_read_v3_meta if version == V3 else _read_v2_meta)(root, info, chosen)
    if not episodes:
        raise DatasetError(f"{root}: the episode metadata lists no episodes")
    episodes.sort(key=lambda e: e.index)
    seen = [e.index for e in episodes]
    if len(set(seen)) != len(seen):
        raise DatasetError(f"{root}: the episode metadata lists an episode_index more than once")
    return _Source(root=root, version=version, info=info, fps=float(info["fps"]), cameras=chosen, tasks=tasks,
                   episodes=episodes, notes=notes)


def _matrix(table, name: str, where: str) -> np.ndarray:
    """A (rows, width) array of a scalar or fixed-length list column."""
    import pyarrow as pa

    column = table.column(name).combine_chunks()
    if column.null_count:
        raise DatasetError(f"{where}: column {name!r} has {column.null_count} missing values")
    n = len(column)
    if pa.types.is_list(column.type) or pa.types.is_large_list(column.type) or \
            pa.types.is_fixed_size_list(column.type):
        values = column.flatten()
        if pa.types.is_nested(values.type):
            raise DatasetError(f"{where}: column {name!r} is nested deeper than a vector; expected one vector a row")
        widths = np.unique(np.diff(column.offsets.to_numpy())) if not pa.types.is_fixed_size_list(column.type) \
            else np.array([column.type.list_size])
        if len(widths) > 1:
            raise DatasetError(f"{where}: column {name!r} changes width between rows ({', '.join(map(str, widths))})")
        width = int(widths[0]) if n else 0
        return values.to_numpy(zero_copy_only=False).reshape(n, width)
    return column.to_numpy(zero_copy_only=False).reshape(n, 1)


class _DataFiles:
    """Rows of one episode from the data parquet files, reading each file once for all the episodes it holds."""

    def __init__(self, columns: list[str]) -> None:
        self.columns = columns
        self._path: Path | None = None
        self._table = None
        self._rows: dict[int, np.ndarray] = {}

    def rows(self, ep: _SourceEpisode):
        import pyarrow.parquet as pq

        if ep.data_file != self._path:
            if not ep.data_file.exists():
                raise DatasetError(f"{ep.data_file}: missing (the data file of episode {ep.index})")
            names = pq.read_schema(ep.data_file).names
            missing = [c for c in self.columns if c not in names]
            if missing:
                raise DatasetError(f"{ep.data_file}: lacks column(s) {', '.join(missing)} (listed in {INFO_PATH})")
            table = pq.read_table(ep.data_file, columns=self.columns)
            episode = table.column("episode_index").to_numpy()
            frame = table.column("frame_index").to_numpy()
            order = np.lexsort((frame, episode))  # by episode, then by frame within it
            uniq, starts, counts = np.unique(episode[order], return_index=True, return_counts=True)
            self._rows = {int(e): order[s:s + c] for e, s, c in zip(uniq, starts, counts)}
            self._path, self._table = ep.data_file, table
        rows = self._rows.get(ep.index)
        if rows is None:
            raise DatasetError(f"{ep.data_file}: holds no rows of episode {ep.index}")
        if len(rows) != ep.length:
            raise DatasetError(f"{ep.data_file}: episode {ep.index} has {len(rows)} rows, its metadata says "
                               f"length {ep.length}")
        return self._table.take(rows)


def _success_column(features: dict) -> str | None:
    for name in SUCCESS_COLUMNS:
        if name in features:
            return name
    for name in features:
        if name.rsplit(".", 1)[-1].lower().endswith("success") and features[name].get("dtype") not in (
                "video", "image", "string"):
            return name
    return None


def _read_success_csv(path) -> dict[int, bool]:
    import pandas as pd

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: success CSV not found (expected columns episode_index,success)")
    df = pd.read_csv(path)
    missing = [c for c in ("episode_index", "success") if c not in df.columns]
    if missing:
        raise ConfigError(f"{path}: lacks column(s) {', '.join(missing)}; expected columns episode_index,success")
    words = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False,
             "1.0": True, "0.0": False}
    out = {}
    for n, (ep, value) in enumerate(zip(df["episode_index"], df["success"]), 2):
        verdict = words.get(str(value).strip().lower())
        if verdict is None:
            raise ConfigError(f"{path}:{n}: success {value!r}; expected true/false, 1/0 or yes/no")
        out[int(ep)] = verdict
    return out


def _first_pass(source: _Source, success_column: str | None, csv: dict[int, bool] | None,
                say) -> tuple[list[_SourceEpisode], list[dict]]:
    """Read every episode's parquet rows (no frames): actions, proprio, task, success. Checks everything that can
    be checked before the (slow) video decoding; returns the episodes to import and the ones skipped."""
    features = source.info["features"]
    has_state = STATE_KEY in features
    has_progress = PROGRESS_COLUMN in features
    columns = ["episode_index", "frame_index", ACTION_KEY]
    columns += [c for c in ("timestamp", "task_index") if c in features]
    columns += [STATE_KEY] * has_state + [success_column] * (success_column is not None and csv is None)
    columns += [PROGRESS_COLUMN] * has_progress
    data = _DataFiles(list(dict.fromkeys(columns)))
    kept, skipped, several_tasks = [], [], []
    widths: dict[str, tuple[int, int]] = {}  # feature -> (width, first episode with it)
    if csv is not None:
        unknown = sorted(set(csv) - {e.index for e in source.episodes})
        if unknown:
            first, last = source.episodes[0].index, source.episodes[-1].index
            raise ConfigError(f"success CSV: episode(s) {', '.join(map(str, unknown[:10]))} are not in "
                              f"{source.root} (it has episodes {first}..{last})")
        absent = [e.index for e in source.episodes if e.index not in csv]
        if absent:
            raise ConfigError(f"success CSV: no verdict for episode(s) {', '.join(map(str, absent[:10]))}"
                              f"{' ...' if len(absent) > 10 else ''} of {source.root}")
    for ep in source.episodes:
        if ep.length < 2:  # one frame: no action with a recorded result, nothing a world model can be scored on
            skipped.append({"episode_index": ep.index, "reason": f"{ep.length} frame(s); at least 2 are needed"})
            continue
        table = data.rows(ep)
        where = f"{ep.data_file} (episode {ep.index})"
        n = ep.length
        actions = _matrix(table, ACTION_KEY, where).astype(np.float32)
        proprio = _matrix(table, STATE_KEY, where).astype(np.float64) if has_state else np.zeros((n, 0))
        for name, value in ((ACTION_KEY, actions), (STATE_KEY, proprio)):
            width, first = widths.setdefault(name, (value.shape[1], ep.index))
            if value.shape[1] != width:
                raise DatasetError(f"{where}: {name!r} has width {value.shape[1]}, episode {first} has {width}; a "
                                   "harness dataset holds one width")
        ep.actions, ep.proprio = actions[:-1], proprio  # the last action has no recorded result: dropped
        ep.timestamps = (table.column("timestamp").to_numpy().astype(np.float64) if "timestamp" in table.column_names
                         else np.arange(n) / source.fps)
        if "task_index" in table.column_names:
            task_indices = table.column("task_index").to_numpy()
            task_index = int(task_indices[0])  # a harness episode has one instruction: the one it starts with
            if (task_indices != task_index).any():
                several_tasks.append(ep.index)
            if task_index not in source.tasks:
                raise DatasetError(f"{where}: task_index {task_index} is not in the tasks table "
                                   f"({', '.join(map(str, sorted(source.tasks)))})")
            ep.instruction = source.tasks[task_index]
        elif len(source.tasks) == 1:
            ep.instruction = next(iter(source.tasks.values()))
        else:
            raise DatasetError(f"{where}: no task_index column, and the tasks table has {len(source.tasks)} tasks")
        if csv is not None:
            flags = np.zeros(n, bool)
            flags[-1] = csv[ep.index]
        else:
            values = _matrix(table, success_column, where)
            if values.shape[1] != 1:
                raise DatasetError(f"{where}: {success_column!r} has width {values.shape[1]}; expected one flag a row")
            column = values[:, 0] != 0
            if success_column.startswith("next."):  # row t: after action t, i.e. frame t + 1's flag
                flags = np.concatenate([[False], column[:-1]])
                flags[-1] = column[-1]  # the final row's verdict is the episode's (LeRobot's reading)
            else:
                flags = column
        ep.sim_success = flags.astype(bool)
        if has_progress:
            ep.progress_column = _matrix(table, PROGRESS_COLUMN, where)[:, 0].astype(np.float32)
        kept.append(ep)
    if not kept:
        raise DatasetError(f"{source.root}: no episode has the two or more frames a harness episode needs")
    for s in skipped:
        say(f"  skipped episode {s['episode_index']}: {s['reason']}")
    if several_tasks:
        say(f"  {len(several_tasks)} episode(s) change task_index mid-episode (e.g. {several_tasks[0]}); each "
            "takes the instruction of its first frame")
    return kept, skipped


def _name_tasks(episodes: list[_SourceEpisode]) -> dict[str, str]:
    """Give each distinct instruction a unique slug; return slug -> instruction."""
    names: dict[str, str] = {}
    by_text: dict[str, str] = {}
    for text in sorted({e.instruction for e in episodes}):
        slug = _task_slug(text)
        if slug in names:  # two instructions with one slug (they differ in case or punctuation only)
            slug = f"{slug}-{hashlib.sha256(text.encode()).hexdigest()[:6]}"
        names[slug], by_text[text] = text, slug
    for e in episodes:
        e.task = by_text[e.instruction]
    return names


def _deal_group(members: list[_SourceEpisode], key: str, val_fraction: float, test_fraction: float,
                seed: int) -> None:
    rng = np.random.default_rng([seed, int(hashlib.sha256(key.encode()).hexdigest()[:8], 16)])
    order = [members[i] for i in rng.permutation(len(members))]
    # one success and one failure first (where there are both): a test split of two or more then holds both
    firsts = [next((e for e in order if bool(e.sim_success[-1]) == outcome), None) for outcome in (True, False)]
    firsts = [e for e in firsts if e is not None]
    order = firsts + [e for e in order if all(e is not f for f in firsts)]
    n = len(order)
    n_test = max(1, round(n * test_fraction)) if n >= 2 and test_fraction > 0 else 0
    n_val = round(n * val_fraction) if val_fraction > 0 else 0
    if n_test + n_val >= n:  # keep at least one training episode
        n_val = max(0, n - 1 - n_test)
    for k, e in enumerate(order):
        e.split = "test" if k < n_test else "val" if k < n_test + n_val else "train"


def _deal_splits(episodes: list[_SourceEpisode], val_fraction: float, test_fraction: float, seed: int) -> None:
    by_task: dict[str, list[_SourceEpisode]] = {}
    for e in episodes:
        by_task.setdefault(e.task, []).append(e)
    singles = [m[0] for m in by_task.values() if len(m) == 1]
    for task, members in sorted(by_task.items()):
        if len(members) > 1:
            _deal_group(members, task, val_fraction, test_fraction, seed)
    if singles:
        _deal_group(sorted(singles, key=lambda e: e.index), "(tasks with one episode)", val_fraction,
                    test_fraction, seed)


def _square(image: np.ndarray, resolution: int) -> np.ndarray:
    """Center-crop to a square, then resize to ``resolution`` (area averaging when shrinking: no aliasing)."""
    import cv2

    h, w = image.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = np.ascontiguousarray(image[top:top + side, left:left + side, :3])
    if side == resolution:
        return crop
    interpolation = cv2.INTER_AREA if side > resolution else cv2.INTER_LINEAR
    return cv2.resize(crop, (resolution, resolution), interpolation=interpolation)


class _VideoReader:
    """Frames of one video file at given times, decoding forward; a video holding many episodes one after the other
    (v3.0) is decoded once from start to end when its episodes are asked for in order."""

    def __init__(self, path: Path) -> None:
        import av

        self.path = path
        if not path.exists():
            raise DatasetError(f"{path}: missing video file")
        try:
            self._container = av.open(str(path))
        except av.error.FFmpegError as e:
            raise DatasetError(f"{path}: cannot be opened as a video ({e})") from None
        if not self._container.streams.video:
            raise DatasetError(f"{path}: has no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._restart()

    def _restart(self) -> None:
        self._decoded = self._container.decode(self._stream)
        self._held = None  # a frame decoded past the last request (the next episode's first)
        self._passed = None  # time of the latest frame decoded and not held

    def _frames(self):
        import av

        if self._held is not None:
            held, self._held = self._held, None
            yield held
        try:
            for frame in self._decoded:
                if frame.pts is not None:
                    yield float(frame.pts * self._stream.time_base), frame
        except av.error.FFmpegError as e:
            raise DatasetError(f"{self.path}: cannot be decoded ({e})") from None

    def frames_at(self, times: np.ndarray, tolerance: float, convert, what: str) -> list[np.ndarray]:
        lo, hi = float(times.min()) - tolerance, float(times.max()) + tolerance
        if self._passed is not None and lo <= self._passed:  # asked for earlier frames: seek back to a keyframe
            self._container.seek(max(0, int(lo / self._stream.time_base)), stream=self._stream, backward=True,
                                 any_frame=False)
            self._restart()
        found_t, found = [], []
        for t, frame in self._frames():
            if t > hi:
                self._held = (t, frame)
                break
            self._passed = t
            if t >= lo:
                found_t.append(t)
                found.append(convert(frame))
        if not found:
            raise DatasetError(f"{self.path}: no frame between {lo:.3f} s and {hi:.3f} s ({what})")
        found_t = np.asarray(found_t)
        right = np.clip(np.searchsorted(found_t, times), 0, len(found_t) - 1)
        left = np.clip(right - 1, 0, len(found_t) - 1)
        nearest = np.where(np.abs(found_t[left] - times) <= np.abs(found_t[right] - times), left, right)
        off = np.abs(found_t[nearest] - times)
        if (off > tolerance).any():
            k = int(np.argmax(off))
            raise DatasetError(f"{self.path}: no frame within {tolerance * 1e3:.1f} ms of {times[k]:.4f} s ({what}; "
                               f"nearest at {found_t[nearest[k]]:.4f} s): the video and the parquet timestamps "
                               "disagree")
        return [found[i] for i in nearest]

    def close(self) -> None:
        self._container.close()


def _decode_image(value, root: Path, what: str) -> np.ndarray:
    """An image feature's cell: {bytes, path} as the Hugging Face ``datasets`` Image type stores it."""
    from PIL import Image

    data = value.get("bytes") if isinstance(value, dict) else None
    path = value.get("path") if isinstance(value, dict) else None
    try:
        if data:
            with Image.open(io.BytesIO(data)) as img:
                return np.asarray(img.convert("RGB"))
        if path and (root / path).exists():
            with Image.open(root / path) as img:
                return np.asarray(img.convert("RGB"))
    except OSError as e:
        raise DatasetError(f"{what}: image cannot be decoded ({e})") from None
    raise DatasetError(f"{what}: image cell has neither bytes nor a readable path ({str(value)[:80]})")


def _fingerprint(source: _Source, episodes: list[_SourceEpisode], success_csv=None) -> str:
    """sha256 over every file the import read (metadata, parquet, videos, the success CSV), in path order: the
    source's identity in the recipe hash, independent of where it lies."""
    h = hashlib.sha256()
    if success_csv is not None:
        h.update(Path(success_csv).read_bytes())
    files = {source.root / INFO_PATH}
    if source.version == V3:
        files |= {source.root / V3_TASKS_PATH, *(source.root / V3_EPISODES_DIR).glob("chunk-*/file-*.parquet")}
    else:
        files |= {source.root / V2_TASKS_PATH, source.root / V2_EPISODES_PATH}
    for e in episodes:
        files.add(e.data_file)
        files |= {path for path, _ in e.videos.values()}
    for path in sorted(files):
        h.update(str(path.relative_to(source.root)).encode())
        with open(path, "rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
    return h.hexdigest()[:16]


class _ConfigDoc:
    """The import's config in the shape ``harness.data.generate.build_manifest`` reads (``env``, ``to_json``)."""

    def __init__(self, config: dict) -> None:
        self.env, self._config = config["env"], config

    def to_json(self) -> dict:
        return self._config


def import_lerobot(src, out, *, cameras=None, success_csv=None, resolution: int = 64, val_fraction: float = 0.1,
                   test_fraction: float = 0.2, seed: int = 0, action_kind: str = "delta",
                   show_progress: bool = False, say=print, overwrite: bool = False) -> Path:
    """Import the local LeRobot dataset ``src`` (v3.0, v2.1 or v2.0) as a harness dataset in ``out``; return ``out``.

    ``cameras``: {LeRobot camera key: harness view name} (or a list of keys) to import only those; default every
    RGB camera, named as the module docstring says. ``success_csv``: a CSV with columns ``episode_index,success``
    giving each episode's verdict (needed when the dataset has no success column; it takes precedence over one).
    ``resolution``: the square side of the harness frames. ``val_fraction``/``test_fraction``/``seed``: the split
    deal. ``action_kind``: "delta" or "absolute", what the actions are (the suite that inverts actions reads it).
    ``overwrite``: replace a harness dataset already in ``out``.
    """
    from tqdm import tqdm

    from harness.data.episode import EpisodeRecord
    from harness.data.generate import build_manifest
    from harness.data.identity import recipe_hash
    from harness.data.plan import EpisodePlan
    from harness.data.reader import DatasetReader
    from harness.data.shards import write_shard, write_sidecar
    from harness.envs.recorded import RECORDED_ENV

    if action_kind not in ACTION_KINDS:
        raise ConfigError(f"action_kind {action_kind!r}: expected one of {', '.join(ACTION_KINDS)}")
    if int(resolution) < 8:
        raise ConfigError(f"resolution must be >= 8, got {resolution!r}")
    if not (0 <= val_fraction < 1 and 0 <= test_fraction < 1 and val_fraction + test_fraction < 1):
        raise ConfigError(f"val_fraction {val_fraction} and test_fraction {test_fraction}: each must be in [0, 1) "
                          "and their sum < 1")
    resolution = int(resolution)
    t0 = time.perf_counter()
    source = _read_source(src, cameras)
    features = source.info["features"]
    column = _success_column(features)
    csv = _read_success_csv(success_csv) if success_csv is not None else None
    if column is None and csv is None:
        raise DatasetError(f"{source.root / INFO_PATH}: no success feature (looked for {', '.join(SUCCESS_COLUMNS)} "
                           "and any *success column) and no success CSV; give success_csv (--success-csv FILE) with "
                           "columns episode_index,success, or add a per-frame success column to the dataset")
    if column is not None and csv is not None:
        say(f"success from {success_csv}, not from the dataset's {column!r} column")
    success_source = f"csv {Path(success_csv).name}" if csv is not None else f"column {column}"
    for note in source.notes:
        say(f"  {note}")

    episodes, skipped = _first_pass(source, column, csv, say)
    instructions = _name_tasks(episodes)
    progress_source = PROGRESS_PROXY
    if PROGRESS_COLUMN in features:
        bad = [e.index for e in episodes
               if not (np.isfinite(e.progress_column).all() and (0 <= e.progress_column).all()
                       and (e.progress_column <= 1).all()
                       and bool(e.progress_column[-1] == 1.0) == bool(e.sim_success[-1]))]
        if bad:
            say(f"  {PROGRESS_COLUMN} disagrees with the successes (or leaves [0, 1]) in episode(s) "
                f"{', '.join(map(str, bad[:10]))}: progress is the proxy instead")
        else:
            progress_source = f"column {PROGRESS_COLUMN}"
    _deal_splits(episodes, val_fraction, test_fraction, seed)

    out = Path(out)
    prepare_out(out, (layout.MANIFEST, layout.PLAN, layout.SHARD_DIR), overwrite, "a harness dataset")
    (out / layout.SHARD_DIR).mkdir()
    tolerance = FRAME_TOLERANCE_PERIODS / source.fps
    image_keys = [k for k in source.cameras if features[k]["dtype"] == "image"]
    image_data = _DataFiles(["episode_index", "frame_index", *image_keys]) if image_keys else None
    readers: dict[str, _VideoReader] = {}  # camera -> the reader of its current file
    buffers: dict[tuple[str, str], list] = {}  # (task, split) -> [(plan, record)] not yet written
    shard_counts: dict[tuple[str, str], int] = {}
    records: list[dict] = []

    def flush(key):
        members = buffers.pop(key)
        k = shard_counts.get(key, 0)
        shard_counts[key] = k + 1
        name = layout.shard_file(key[0], k, key[1])
        planned = [(EpisodePlan(**{**plan.to_json(), "shard": name}), rec) for plan, rec in members]
        record = write_shard(out / name, RECORDED_ENV, planned, compression_level=4)
        write_sidecar((out / name).with_suffix(".json"), record)
        records.append(record)

    def convert(frame) -> np.ndarray:
        return _square(frame.to_ndarray(format="rgb24"), resolution)

    bar = tqdm(total=len(episodes), unit="ep", desc=f"import {source.root.name}", disable=not show_progress,
               file=sys.stderr)
    try:
        for ep in episodes:
            frames = {}
            for key, (path, start) in ep.videos.items():
                if key not in readers or readers[key].path != path:
                    if key in readers:
                        readers.pop(key).close()
                    readers[key] = _VideoReader(path)
                frames[source.cameras[key]] = np.stack(readers[key].frames_at(
                    start + ep.timestamps, tolerance, convert, f"episode {ep.index}, camera {key}"))
            if image_data is not None:
                table = image_data.rows(ep)
                for key in image_keys:
                    cells = table.column(key).to_pylist()
                    frames[source.cameras[key]] = np.stack([
                        _square(_decode_image(c, source.root, f"{ep.data_file} episode {ep.index} {key} row {i}"),
                                resolution) for i, c in enumerate(cells)])
            T = ep.length - 1
            success = bool(ep.sim_success[-1])
            if progress_source == PROGRESS_PROXY:
                progress = (np.arange(T + 1, dtype=np.float32) / np.float32(T) if success
                            else np.zeros(T + 1, np.float32))
            else:
                progress = ep.progress_column
            rising = np.flatnonzero(ep.sim_success)
            record = EpisodeRecord(
                task=ep.task, instruction=ep.instruction, policy=RECORDED_POLICY, noise=0.0, seed=ep.index,
                frames={source.cameras[k]: frames[source.cameras[k]] for k in source.cameras},
                actions=np.ascontiguousarray(ep.actions, np.float32), states=np.zeros((T + 1, 0), np.float64),
                proprio=np.ascontiguousarray(ep.proprio, np.float64), progress=progress.astype(np.float32),
                sim_success=ep.sim_success,
                attrs={"first_success_step": int(rising[0]) if len(rising) else -1,
                       "source_episode_index": ep.index})
            plan = EpisodePlan(task=ep.task, index=ep.index, seed=ep.index, policy=RECORDED_POLICY, split=ep.split,
                               shard="")
            key = (ep.task, ep.split)
            buffers.setdefault(key, []).append((plan, record))
            if len(buffers[key]) >= SHARD_EPISODES:
                flush(key)
            held = sum(f.nbytes for m in buffers.values() for _, r in m for f in r.frames.values())
            if held > BUFFER_BYTES:  # many tasks interleaved: write the partial shards rather than hold them all
                for k in list(buffers):
                    flush(k)
            ep.actions = ep.proprio = None  # in the shard now
            bar.update(1)
        for k in sorted(buffers):
            flush(k)
    finally:
        bar.close()
        for reader in readers.values():
            reader.close()

    config = {
        "env": RECORDED_ENV,
        "tasks": sorted(instructions),
        "views": list(source.cameras.values()),
        "resolution": resolution,
        "episodes": len(episodes),
        "val_fraction": float(val_fraction),
        "test_fraction": float(test_fraction),
        "seed": int(seed),
        "action_kind": action_kind,
        "success_source": success_source,
        "progress_source": progress_source,
        "states": "none: recorded data has no simulator state; states are (T+1, 0) arrays",
        "alignment": "frame t is before action t; the last LeRobot row's action (no recorded result) is dropped",
        "instructions": instructions,
        "source": {
            "format": "lerobot",
            "path": str(source.root.resolve()),
            "codebase_version": source.version,
            "fps": source.fps,
            "robot_type": source.info.get("robot_type"),
            "total_episodes": len(source.episodes),
            "cameras": dict(source.cameras),
            "action_feature": ACTION_KEY,
            "proprio_feature": STATE_KEY if STATE_KEY in features else None,
            "resize": f"center crop to a square, area resize to {resolution}x{resolution} (uint8 RGB)",
            "skipped_episodes": skipped,
            "fingerprint": _fingerprint(source, episodes, success_csv),
        },
    }
    # the same source imported the same way is the same recipe on every machine: the local path stays out
    recipe_doc = {**config, "source": {k: v for k, v in config["source"].items() if k != "path"}}
    recipe = recipe_hash(recipe_doc, IMPORT_VERSION, layout.FORMAT_VERSION, exclude=())
    manifest = build_manifest(_ConfigDoc(config), recipe, records, generation_s=time.perf_counter() - t0,
                              resumed_shards=0)
    manifest["plan_version"] = IMPORT_VERSION  # this module's mapping, not the generator's episode plan
    manifest["imported_from"] = "lerobot"
    # read directly by what needs them (the action-inverting suite; reports), as well as inside the config
    manifest["action_kind"], manifest["progress_source"] = action_kind, progress_source
    manifest["versions"].update(_package_versions("av", "pyarrow", "pandas"))
    tmp = out / (layout.MANIFEST + ".partial")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out / layout.MANIFEST)
    DatasetReader(out, verify=True).close()  # what every suite opens: fail here, not in a later run
    n_split = {s: len(v) for s, v in manifest["splits"].items()}
    say(f"imported {len(episodes)} episodes ({manifest['steps']} steps) of {source.root} (LeRobot {source.version}, "
        f"{source.fps:g} fps) into {out}: views {', '.join(f'{v} <- {k}' for k, v in source.cameras.items())}; "
        f"success from {success_source}; progress: {progress_source}; splits "
        + ", ".join(f"{s} {n}" for s, n in n_split.items())
        + f"; recipe {recipe}, content {manifest['content_hash']}")
    return out


def _package_versions(*names: str) -> dict:
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out

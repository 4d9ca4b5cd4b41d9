"""The LeRobot dataset format as ``harness.data.lerobot`` reads and writes it: the file layouts, the feature keys,
LeRobot's own limits, and what both directions share.

The two layouts (as LeRobot's own ``datasets`` code writes them) are described in ``harness.data.lerobot.reading``;
``harness.data.lerobot.writing`` writes v3.0.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from harness.errors import ConfigError

#: the LeRobot layouts read; v2.0 and v2.1 differ only in their statistics files, which are not read
V3 = "v3.0"
V2 = ("v2.0", "v2.1")
INFO_PATH = "meta/info.json"
V3_TASKS_PATH = "meta/tasks.parquet"
V3_EPISODES_DIR = "meta/episodes"
V2_TASKS_PATH = "meta/tasks.jsonl"
V2_EPISODES_PATH = "meta/episodes.jsonl"
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V3_EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
#: LeRobot's own limits: files per chunk directory, and the size at which a video file is closed
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_IN_MB = 100
VIDEO_FILE_SIZE_IN_MB = 200

ACTION_KEY = "action"
STATE_KEY = "observation.state"
IMAGES_PREFIX = "observation.images."
#: the harness's own progress labels, as export_lerobot writes them
PROGRESS_COLUMN = "harness.progress"


def prepare_out(out: Path, names: tuple[str, ...], overwrite: bool, what: str) -> None:
    """Make ``out`` ready for a dataset whose top-level entries are ``names``: refused when it holds any of them,
    unless ``overwrite`` (then they are removed first); created when missing."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    present = [n for n in names if (out / n).exists()]
    if present and not overwrite:
        raise ConfigError(f"{out} already holds {what} ({', '.join(present)}); choose another output directory or "
                          "pass overwrite=True (--overwrite)")
    for n in present:
        p = out / n
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)

"""Writing and checking shard files (HDF5, lossless gzip frames) and their JSON sidecars."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import h5py
import numpy as np

from harness.data import layout
from harness.data.episode import EpisodeRecord
from harness.data.identity import episode_digests
from harness.data.plan import EpisodePlan
from harness.errors import DatasetError


def sha256_file(path: Path, bufsize: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(bufsize):
            h.update(chunk)
    return h.hexdigest()


def write_shard(path: Path, env_name: str, episodes: list[tuple[EpisodePlan, EpisodeRecord]],
                compression_level: int) -> dict:
    """Write ``episodes`` to ``path`` atomically (``.partial`` then rename); return the sidecar record."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".partial")
    comp = dict(compression="gzip", compression_opts=compression_level) if compression_level > 0 else {}
    with h5py.File(tmp, "w") as f:
        data = f.create_group(layout.DATA_GROUP)
        data.attrs["env"] = env_name
        data.attrs["format_version"] = layout.FORMAT_VERSION
        for plan, rec in episodes:
            g = f.create_group(layout.EPISODE_GROUP.format(index=plan.index))
            attrs = {"task": rec.task, "instruction": rec.instruction, "policy": rec.policy, "noise": rec.noise,
                     "seed": rec.seed, "success": rec.success, "num_samples": rec.length, "split": plan.split,
                     "episode_id": plan.episode_id, **rec.attrs}
            for k, v in attrs.items():
                g.attrs[k] = v
            for view, frames in rec.frames.items():
                # one chunk per frame: random access to any frame reads one compressed chunk
                g.create_dataset(layout.IMAGE_KEY.format(view=view), data=frames,
                                 chunks=(1, *frames.shape[1:]), **comp)
            # byte-shuffle + gzip: lossless, and the simulator state (~270 float64 a step) shrinks several-fold
            fcomp = dict(comp, shuffle=True) if comp else {}
            g.create_dataset(layout.PROPRIO_KEY, data=rec.proprio, **fcomp)
            g.create_dataset(layout.ACTIONS_KEY, data=rec.actions, **fcomp)
            g.create_dataset(layout.STATES_KEY, data=rec.states, **fcomp)
            g.create_dataset(layout.PROGRESS_KEY, data=rec.progress)
            g.create_dataset(layout.SIM_SUCCESS_KEY, data=rec.sim_success)
    os.replace(tmp, path)
    return {
        "file": str(Path(layout.SHARD_DIR) / path.name),
        "sha256": sha256_file(path),
        "bytes": path.stat().st_size,
        "episodes": [
            {**plan.to_json(), "episode_id": plan.episode_id, "success": rec.success, "length": rec.length,
             "noise": rec.noise, "first_success_step": rec.attrs["first_success_step"],
             "final_progress": float(rec.progress[-1]),
             # the content identity (harness.data.identity): a digest of each array group, from the arrays
             "digests": episode_digests(rec)}
            for plan, rec in episodes
        ],
    }


def write_sidecar(path: Path, record: dict) -> None:
    tmp = Path(str(path) + ".partial")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, path)


def finished_shard(root: Path, shard: str, expected: list[EpisodePlan]) -> dict | None:
    """The sidecar record of a finished, intact shard, or None if it must be (re)generated."""
    h5 = root / shard
    side = h5.with_suffix(".json")
    if not (h5.exists() and side.exists()):
        return None
    try:
        record = json.loads(side.read_text())
    except (json.JSONDecodeError, OSError):
        return None
    planned = [p.to_json() for p in expected]
    got = [{k: e[k] for k in planned[0]} for e in record.get("episodes", [])] if planned else []
    if got != planned or record.get("bytes") != h5.stat().st_size or record.get("sha256") != sha256_file(h5):
        return None
    return record


def read_array(f: h5py.File, key: str, file: Path, expected_dtype, expected_shape) -> np.ndarray:
    """Read dataset ``key`` checking dtype and shape (``None`` entries match any size)."""
    if key not in f:
        raise DatasetError(f"{file}: missing field {key!r}")
    ds = f[key]
    shape_ok = len(ds.shape) == len(expected_shape) and all(
        e is None or e == s for e, s in zip(expected_shape, ds.shape))
    if ds.dtype != np.dtype(expected_dtype) or not shape_ok:
        raise DatasetError(f"{file}: field {key!r} is {ds.dtype} {ds.shape}, expected {np.dtype(expected_dtype)} "
                           f"{tuple('*' if e is None else e for e in expected_shape)}")
    return ds

"""Reading datasets: verified manifest, whole episodes (evaluation) and random-access windows (training).

A window at time ``t`` (``docs/design.md#datasets``; paper Sec. 3.2.2 for the sparse keyframe history):
    history   frames at t - K·stride, ..., t - stride (clamped at 0)  uint8 (K, H, W, 3) per view
    current   frame at t                                              uint8 (H, W, 3)     per view
    actions   a_t .. a_{t+Δ-1}                                        float32 (Δ, A)
    target    frame at t + Δ                                          uint8 (H, W, 3)     per view
    progress  label at t + Δ                                          float32 ()
``history_frame_index`` gives the absolute frame indices of the history (the paper feeds them as text).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from harness.data import layout
from harness.data.shards import read_array, sha256_file
from harness.errors import DatasetError, did_you_mean


#: the most bytes of frames a trainer holds in memory (the VAE, the image tokenizer, the success judge): above it,
#: it keeps every k-th frame of each episode (``frame_stride``) and says so, so a paper-scale dataset trains in a
#: bounded host memory (~4 GiB) instead of all of it (Meta-World at 256², three views: ~50 GB)
FRAME_CACHE_MAX_BYTES = 4 << 30


def frame_stride(reader: "DatasetReader", refs, views: int, max_bytes: int | None = None) -> int:
    """The k for which every k-th frame of ``refs`` in ``views`` views fits in ``max_bytes`` (default
    ``FRAME_CACHE_MAX_BYTES``): 1 when everything fits."""
    import math

    cap = FRAME_CACHE_MAX_BYTES if max_bytes is None else int(max_bytes)
    per_frame = int(views) * reader.resolution ** 2 * 3
    lengths = [r.length + 1 for r in refs]
    k = max(1, math.ceil(sum(lengths) * per_frame / cap))
    while k < max(lengths, default=1) and sum(math.ceil(n / k) for n in lengths) * per_frame > cap:
        k += 1  # each episode keeps ceil(n / k) frames (its first, then every k-th)
    return k


@dataclass(frozen=True)
class EpisodeRef:
    """Summary of one episode from the manifest (no frames)."""

    episode_id: str
    task: str
    index: int
    seed: int
    policy: str
    noise: float
    split: str
    success: bool
    length: int  # number of actions T
    shard: str


@dataclass
class Episode:
    ref: EpisodeRef
    instruction: str
    frames: dict[str, np.ndarray]  # view -> uint8 (T+1, H, W, 3)
    actions: np.ndarray  # float32 (T, A)
    states: np.ndarray  # float64 (T+1, S)
    proprio: np.ndarray  # float64 (T+1, P)
    progress: np.ndarray  # float32 (T+1,)
    sim_success: np.ndarray  # bool (T+1,)


@dataclass
class Window:
    ref: EpisodeRef
    t: int
    instruction: str
    history: dict[str, np.ndarray]
    history_frame_index: np.ndarray  # int64 (K,)
    current: dict[str, np.ndarray]
    actions: np.ndarray
    target: dict[str, np.ndarray]
    target_progress: float


def _take(ds, idx: np.ndarray, res: int) -> np.ndarray:
    """``ds[idx]`` for possibly repeated indices (h5py wants strictly increasing ones)."""
    if len(idx) == 0:
        return np.zeros((0, res, res, 3), np.uint8)
    uniq, inverse = np.unique(idx, return_inverse=True)
    return ds[list(uniq)][inverse]


class DatasetReader:
    """Open a dataset directory. ``verify=True`` checks every shard's size and sha256 against the manifest."""

    def __init__(self, root: str | Path, verify: bool = True) -> None:
        self.root = Path(root)
        mpath = self.root / layout.MANIFEST
        if not mpath.exists():
            hint = " (generation did not finish: run `harness data generate` again to resume)" \
                if (self.root / layout.PLAN).exists() else ""
            raise DatasetError(f"{mpath}: missing dataset manifest{hint}")
        try:
            self.manifest = json.loads(mpath.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{mpath}: not valid JSON ({e})") from None
        if "recipe_hash" not in self.manifest and "dataset_hash" in self.manifest:
            raise DatasetError(f"{mpath}: made by an older harness (one hash of the shard files, no recipe and content "
                               "identity); generate it again: harness data generate --overwrite (with its --out)")
        for key in ("format_version", "config", "shards", "splits", "recipe_hash", "content_hash"):
            if key not in self.manifest:
                raise DatasetError(f"{mpath}: missing key {key!r}")
        if self.manifest["format_version"] != layout.FORMAT_VERSION:
            raise DatasetError(f"{mpath}: format_version {self.manifest['format_version']}, "
                               f"expected {layout.FORMAT_VERSION}")
        self.config = self.manifest["config"]
        self.views = tuple(self.config["views"])
        self.resolution = int(self.config["resolution"])
        self._refs: dict[str, EpisodeRef] = {}
        for shard in self.manifest["shards"]:
            path = self.root / shard["file"]
            if not path.exists():
                raise DatasetError(f"{path}: shard file listed in the manifest is missing")
            if path.stat().st_size != shard["bytes"]:
                raise DatasetError(f"{path}: {path.stat().st_size} bytes, manifest expects {shard['bytes']} "
                                   "(truncated or replaced)")
            if verify and sha256_file(path) != shard["sha256"]:
                raise DatasetError(f"{path}: sha256 does not match the manifest (corrupt or modified)")
            for e in shard["episodes"]:
                self._refs[e["episode_id"]] = EpisodeRef(
                    episode_id=e["episode_id"], task=e["task"], index=e["index"], seed=e["seed"],
                    policy=e["policy"], noise=e["noise"], split=e["split"], success=e["success"],
                    length=e["length"], shard=shard["file"])
        self._files: dict[str, h5py.File] = {}

    @property
    def recipe_hash(self) -> str:
        """What was asked for: the same on every machine (``harness.data.identity``); checkpoints are keyed by it."""
        return self.manifest["recipe_hash"]

    @property
    def content_hash(self) -> str:
        """What this machine generated: a digest of every episode's arrays (``harness.data.identity``)."""
        return self.manifest["content_hash"]

    @property
    def splits_generated(self) -> tuple[str, ...]:
        """The splits whose every episode is in this dataset (a run that reads only the test split may generate
        only that one: ``harness.data.generate.generate_dataset(splits=...)``)."""
        return tuple(self.manifest.get("splits_generated", layout.SPLITS))

    def content_hash_of(self, split: str) -> str:
        """The content hash of one split's episodes: what a run reading that split depends on, whichever other
        splits are present."""
        from harness.data.identity import content_hash

        ids = {r.episode_id for r in self.episodes(split=split)}
        return content_hash({e: d for e, d in self.episode_digests().items() if e in ids})

    def episode_digests(self) -> dict[str, dict[str, str]]:
        """Episode id -> the digest of each of its array groups (``harness.data.identity.ARRAY_GROUPS``)."""
        return {e["episode_id"]: e["digests"] for shard in self.manifest["shards"] for e in shard["episodes"]}

    # ---- selection -----------------------------------------------------------------------------------------
    def episodes(self, split: str | None = None, task: str | None = None,
                 success: bool | None = None) -> list[EpisodeRef]:
        if split is not None and split not in layout.SPLITS:
            raise did_you_mean(split, layout.SPLITS, "split")
        return [r for r in self._refs.values()
                if (split is None or r.split == split) and (task is None or r.task == task)
                and (success is None or r.success == success)]

    def ref(self, episode_id: str) -> EpisodeRef:
        if episode_id not in self._refs:
            raise did_you_mean(episode_id, self._refs, "episode")
        return self._refs[episode_id]

    def test_success(self) -> list[EpisodeRef]:
        """D_succ of Table 1: test episodes the simulator judged successful."""
        return [self.ref(i) for i in self.manifest["test_success"]]

    def test_failure(self) -> list[EpisodeRef]:
        """D_fail of Table 1: test episodes the simulator judged failed."""
        return [self.ref(i) for i in self.manifest["test_failure"]]

    # ---- access --------------------------------------------------------------------------------------------
    def _file(self, shard: str) -> h5py.File:
        f = self._files.get(shard)
        if f is None:
            path = self.root / shard
            try:
                f = h5py.File(path, "r")
            except OSError as e:
                raise DatasetError(f"{path}: cannot be read as HDF5 ({e})") from None
            self._files[shard] = f
        return f

    def _group(self, ref: EpisodeRef) -> h5py.Group:
        f = self._file(ref.shard)
        key = layout.EPISODE_GROUP.format(index=ref.index)
        if key not in f:
            raise DatasetError(f"{self.root / ref.shard}: missing group {key!r} for episode {ref.episode_id}")
        return f[key]

    def _check_views(self, views) -> tuple[str, ...]:
        views = self.views if views is None else tuple(views)
        for v in views:
            if v not in self.views:
                raise DatasetError(f"{self.root}: dataset has no view {v!r}; it has {', '.join(self.views)}")
        return views

    def _images(self, ref: EpisodeRef, view: str):
        res = self.resolution
        return read_array(self._group(ref), layout.IMAGE_KEY.format(view=view), self.root / ref.shard,
                          np.uint8, (ref.length + 1, res, res, 3))

    def load_episode(self, ref: EpisodeRef | str, views=None) -> Episode:
        ref = self.ref(ref) if isinstance(ref, str) else ref
        views = self._check_views(views)
        g, file, T = self._group(ref), self.root / ref.shard, ref.length
        ep = Episode(
            ref=ref, instruction=str(g.attrs.get("instruction", "")),
            frames={v: self._images(ref, v)[()] for v in views},
            actions=read_array(g, layout.ACTIONS_KEY, file, np.float32, (T, None))[()],
            states=read_array(g, layout.STATES_KEY, file, np.float64, (T + 1, None))[()],
            proprio=read_array(g, layout.PROPRIO_KEY, file, np.float64, (T + 1, None))[()],
            progress=read_array(g, layout.PROGRESS_KEY, file, np.float32, (T + 1,))[()],
            sim_success=read_array(g, layout.SIM_SUCCESS_KEY, file, np.bool_, (T + 1,))[()],
        )
        if bool(ep.sim_success[-1]) != ref.success:
            raise DatasetError(f"{file}: episode {ref.episode_id} success flag disagrees with the manifest")
        return ep

    def window_starts(self, ref: EpisodeRef, chunk: int) -> range:
        """Valid window times ``t`` for chunk length Δ: ``0 <= t <= T - Δ``."""
        return range(0, max(0, ref.length - chunk + 1))

    def window(self, ref: EpisodeRef | str, t: int, chunk: int, history: int = 0, stride: int = 1,
               views=None, history_views=None) -> Window:
        """Random access to one training window (reads only the frames it needs)."""
        ref = self.ref(ref) if isinstance(ref, str) else ref
        views = self._check_views(views)
        history_views = self._check_views(history_views if history_views is not None else views[:1])
        if not 0 <= t <= ref.length - chunk:
            raise IndexError(f"{ref.episode_id}: window t={t}, Δ={chunk} outside 0..{ref.length - chunk}")
        g, file = self._group(ref), self.root / ref.shard
        hist_idx = np.array([max(0, t - k * stride) for k in range(history, 0, -1)], dtype=np.int64)
        imgs = {v: self._images(ref, v) for v in set(views) | set(history_views)}
        actions = read_array(g, layout.ACTIONS_KEY, file, np.float32, (ref.length, None))[t:t + chunk]
        progress = read_array(g, layout.PROGRESS_KEY, file, np.float32, (ref.length + 1,))[t + chunk]
        return Window(
            ref=ref, t=t, instruction=str(g.attrs.get("instruction", "")),
            history={v: _take(imgs[v], hist_idx, self.resolution) for v in history_views},
            history_frame_index=hist_idx,
            current={v: imgs[v][t] for v in views},
            actions=np.asarray(actions),
            target={v: imgs[v][t + chunk] for v in views},
            target_progress=float(progress),
        )

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __getstate__(self):  # DataLoader workers reopen files after pickling
        d = self.__dict__.copy()
        d["_files"] = {}
        return d

"""A PyTorch ``Dataset`` of training windows over a ``DatasetReader``."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from harness.data.reader import DatasetReader


class WindowDataset(Dataset):
    """All windows of a split for a fixed chunk length Δ, history size K and stride.

    Items (``v`` over views; uint8 frames as ``(3, H, W)`` tensors):
        ``current/<v>`` (3, H, W) · ``target/<v>`` (3, H, W) · ``history/<v>`` (K, 3, H, W) for the history
        views · ``history_index`` int64 (K,) · ``actions`` float32 (Δ, A) · ``progress`` float32 () ·
        ``instruction`` str · ``episode_id`` str · ``t`` int
    """

    def __init__(self, reader: DatasetReader, split: str, chunk: int, history: int = 0, stride: int = 1,
                 views=None, history_views=None) -> None:
        self.reader, self.chunk, self.history, self.stride = reader, chunk, history, stride
        self.views, self.history_views = views, history_views
        self.index = [(ref, t) for ref in reader.episodes(split=split) for t in reader.window_starts(ref, chunk)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        ref, t = self.index[i]
        w = self.reader.window(ref, t, self.chunk, self.history, self.stride, self.views, self.history_views)

        def chw(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(np.moveaxis(x, -1, -3)))

        item = {f"current/{v}": chw(x) for v, x in w.current.items()}
        item.update({f"target/{v}": chw(x) for v, x in w.target.items()})
        item.update({f"history/{v}": chw(x) for v, x in w.history.items()})
        item.update(history_index=torch.from_numpy(w.history_frame_index), actions=torch.from_numpy(w.actions),
                    progress=torch.tensor(w.target_progress, dtype=torch.float32), instruction=w.instruction,
                    episode_id=ref.episode_id, t=t)
        return item

"""Trainers hold a bounded share of a dataset's frames: on a dataset larger than the frame cache, the VAE's and
the success judge's loaders keep every k-th frame of each episode, and their peak allocation while loading stays
near what they keep plus the episode being read (measured with tracemalloc, which sees numpy's buffers), not the
dataset's size. The smoke dataset stands in for a large one by a cap a fraction of its size."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest


@pytest.fixture(scope="module")
def reader(suite_dataset):
    from harness.data.reader import DatasetReader

    return DatasetReader(suite_dataset)


def _split_bytes(reader, split, views) -> int:
    return sum((r.length + 1) * len(views) * reader.resolution ** 2 * 3 for r in reader.episodes(split=split))


def _peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_vae_frames_stay_under_the_cap_on_a_dataset_larger_than_it(reader):
    from adapters.latent_diffusion.vae import _frames

    views = tuple(reader.views)
    total = _split_bytes(reader, "train", views)
    cap = total // 6
    full = _frames(reader, "train", views, log=lambda *_: None)
    assert full.nbytes == total
    said = []
    strided, peak = _peak(lambda: _frames(reader, "train", views, log=said.append, max_bytes=cap))
    assert strided.nbytes <= cap and "keeping one frame in" in said[0]
    largest_episode = max(_peak(lambda: reader.load_episode(r, views=views))[1] for r in reader.episodes("train"))
    # what loading holds at its peak: the kept frames (their parts and the concatenation) and the episode being
    # read, whatever the dataset's size
    assert peak <= 2 * strided.nbytes + 2 * largest_episode
    np.testing.assert_array_equal(strided[0], full[0])


def test_judge_frames_keep_every_final_frame_under_the_cap(reader):
    from harness.data.reader import frame_stride
    from harness.judges.evaluation import load_split_frames

    refs = sorted(reader.episodes(split="train"), key=lambda r: r.episode_id)
    view = reader.views[0]
    full = load_split_frames(reader, refs, view)
    cap = full.frames.nbytes // 5
    stride = frame_stride(reader, refs, 1, cap)
    assert stride >= 5
    part, peak = _peak(lambda: load_split_frames(reader, refs, view, stride))
    assert part.frames.nbytes <= cap + len(refs) * reader.resolution ** 2 * 3  # + one final frame an episode
    assert part.final.sum() == len(refs) == full.final.sum()
    np.testing.assert_array_equal(part.frames[part.final], full.frames[full.final])
    assert np.array_equal(part.success[part.final], full.success[full.final])
    largest_episode = max(_peak(lambda: reader.load_episode(r, views=(view,)))[1] for r in refs)
    assert peak <= 2 * part.frames.nbytes + 2 * largest_episode

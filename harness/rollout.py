"""Imagined rollouts: drive a world model over rollout requests in batches, validating every output.

docs/protocols.md: a rollout starts from the real frames of every view at its request's ``start`` (o_0 for the
whole-episode suites) and the instruction; each next step conditions
on the model's own earlier predictions (the adapter's session state), never on later ground truth.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from harness.data.reader import DatasetReader, Episode
from harness.suites.base import RolloutOutput, RolloutRequest
from harness.world_model import EpisodeContext, RolloutStart, WorldModel, validate_prediction


def batches_by_length(requests: list[RolloutRequest], batch_size: int) -> list[list[RolloutRequest]]:
    """Batches of requests of similar length (sorted by chunk count, stable), so padding wastes little.

    Requests that share a ``group`` stay in one batch (a group larger than ``batch_size`` is one batch of its
    own), so a suite's ``score`` sees them together; ungrouped requests are packed as they come.
    """
    units: list[list[RolloutRequest]] = []
    where: dict[str, int] = {}
    for r in requests:
        if r.group is None:
            units.append([r])
        elif r.group in where:
            units[where[r.group]].append(r)
        else:
            where[r.group] = len(units)
            units.append([r])
    units.sort(key=lambda u: max(r.n_chunks for r in u))  # stable: equal lengths keep the request order
    batches: list[list[RolloutRequest]] = []
    for unit in units:
        if batches and len(batches[-1]) + len(unit) <= batch_size:
            batches[-1].extend(unit)
        else:
            batches.append(list(unit))
    return batches


def imagine(model: WorldModel, requests: list[RolloutRequest], reader: DatasetReader, views: tuple[str, ...],
            chunk: int, batch_size: int, env: str) -> Iterator[tuple[list[RolloutRequest], list[RolloutOutput],
                                                                     dict[str, Episode]]]:
    """Yield ``(batch, outputs, episodes)`` for each batch of requests.

    Sessions of one batch may have different lengths: a finished session is stepped with zero actions until the
    longest one ends, and its extra outputs are dropped. ``episodes`` are the loaded episodes of the batch (the
    suites score against them without reading the files again). Sessions start from every view the model
    supports (it may condition on views the suite does not score); ``views`` are the ones returned and checked.
    """
    caps = model.capabilities()
    name = model.result_key
    resolution = reader.resolution
    # a session starts from every view the model supports (it may condition on views the suite does not score)
    start_views = tuple(views) if caps.views is None else \
        tuple(v for v in reader.views if v in caps.views or v in views)
    cached = _cache_paths(model, requests, reader, views, chunk, env) if model.cacheable_rollouts else {}
    for batch in batches_by_length(requests, batch_size):
        episodes = {r.ref.episode_id: reader.load_episode(r.ref, views=start_views) for r in batch}
        if cached:  # a rollout of the dataset alone: read back where an earlier run left it (harness/rollout_cache.py)
            from harness import rollout_cache

            outputs = [rollout_cache.read(cached[r.key], views) for r in batch]
            if all(o is not None for o in outputs):
                yield batch, outputs, episodes
                continue
        ids = [r.key for r in batch]
        eps = [episodes[r.ref.episode_id] for r in batch]
        start = RolloutStart(
            session_ids=ids,
            frames={v: np.stack([ep.frames[v][r.start] for r, ep in zip(batch, eps)]) for v in start_views},
            instructions=[ep.instruction for ep in eps],
            chunk=chunk,
            # privileged facts only for the reference adapters that declare they read the simulator
            context=[EpisodeContext(r.ref.episode_id, env, r.ref.task, r.ref.seed,
                                    prefix_actions=ep.actions[:r.start]) for r, ep in zip(batch, eps)]
            if caps.privileged else [],
            proprio=np.stack([ep.proprio[r.start] for r, ep in zip(batch, eps)]),
        )
        model.start(start)
        K = max(r.n_chunks for r in batch)
        A = batch[0].chunks.shape[-1]
        frames = {v: [start.frames[v]] for v in views}
        progress = []
        for k in range(K):
            actions = np.zeros((len(batch), chunk, A), dtype=np.float32)
            for i, r in enumerate(batch):
                if k < r.n_chunks:
                    actions[i] = r.chunks[k]
            pred = validate_prediction(name, model.step(actions), ids, views, resolution, caps.progress)
            for v in views:
                frames[v].append(pred.frames[v])
            if caps.progress:
                progress.append(pred.progress)
        model.end()
        stacked = {v: np.stack(f, axis=1) for v, f in frames.items()}  # (B, K+1, H, W, 3)
        prog = np.stack(progress, axis=1) if caps.progress and progress else None
        outputs = [RolloutOutput(frames={v: stacked[v][i, :r.n_chunks + 1] for v in views},
                                 progress=None if prog is None else prog[i, :r.n_chunks])
                   for i, r in enumerate(batch)]
        if cached:
            from harness import rollout_cache

            for r, o in zip(batch, outputs):
                rollout_cache.write(cached[r.key], o)
        yield batch, outputs, episodes


def _cache_paths(model: WorldModel, requests, reader: DatasetReader, views, chunk: int, env: str) -> dict:
    """Request key -> the cache file of its rollout by ``model`` (an adapter whose rollouts depend on the dataset
    alone)."""
    from harness import rollout_cache

    root = rollout_cache.cache_dir(model.name)
    out = {}
    for r in requests:
        key = rollout_cache.rollout_key(model.name, env, reader.content_hash, r, views, reader.resolution, chunk)
        out[r.key] = root / key[:2] / f"{key}.npz"
    return out

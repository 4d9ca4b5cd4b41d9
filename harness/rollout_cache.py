"""Rollouts that depend on the dataset alone, cached across runs (``$HARNESS_CACHE/rollouts/``).

The oracle's rollout of a request is the simulator replaying the request's actions from the episode's own
start: a function of the dataset's content, the request (episode, start, chunks), the views and resolution, and
the code that simulates (the platform backend, the oracle adapter, the simulator packages). The shuffle suite
alone re-simulates 780 of them at quick; any later run, in another run directory (the main job, then
``harness reproduce``; a suite re-run with another model), reads them back instead. Each rollout is one
``.npz`` (every returned view's frames, the progress labels), written atomically and keyed by a digest of all
of the above, so a change to any of them misses the cache rather than reading a stale rollout. An adapter opts
in with ``WorldModel.cacheable_rollouts``; a reference row derived from the oracle's rollouts (tokenized-oracle,
vae-oracle) derives from the cached ones as it would from fresh ones.
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path

import numpy as np

from harness.suites.base import RolloutOutput, RolloutRequest

ROLLOUTS = "rollouts"
#: bumped when what a cached rollout holds, or how its key is made, changes
CACHE_VERSION = 1


@functools.cache
def code_version(model_name: str, env: str) -> str:
    """A digest of the code a cached rollout depends on: the model's adapter package, the platform backends
    (``harness/envs``), this module and the simulator packages' versions."""
    import importlib
    from importlib import metadata

    from harness.envs import env_backend_class

    h = hashlib.sha256()
    adapter_dir = Path(importlib.import_module(type_module(model_name)).__file__).parent
    envs_dir = Path(__file__).parent / "envs"
    for path in sorted([*adapter_dir.glob("*.py"), *envs_dir.glob("*.py"), *envs_dir.glob("*.toml"),
                        Path(__file__)]):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    for dist in env_backend_class(env).requirements:
        try:
            h.update(f"{dist}=={metadata.version(dist)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist}: absent".encode())
    return h.hexdigest()[:16]


def type_module(model_name: str) -> str:
    from harness.models import ADAPTERS

    return ADAPTERS.get(model_name).__module__


def rollout_key(model_name: str, env: str, content_hash: str, request: RolloutRequest, views, resolution: int,
                chunk: int) -> str:
    doc = {"version": CACHE_VERSION, "model": model_name, "env": env, "content": content_hash,
           "code": code_version(model_name, env), "episode": request.ref.episode_id, "start": int(request.start),
           "chunk": int(chunk), "views": list(views), "resolution": int(resolution),
           "chunks": hashlib.sha256(np.ascontiguousarray(request.chunks, dtype=np.float32).tobytes()).hexdigest(),
           "chunks_shape": list(request.chunks.shape)}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:32]


def cache_dir(model_name: str) -> Path:
    from harness.paths import default_cache

    return default_cache() / ROLLOUTS / model_name


def read(path: Path, views) -> RolloutOutput | None:
    """The cached rollout at ``path`` (None if absent or unreadable: it is simulated again)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if not all(f"frames/{v}" in z.files for v in views):
                return None
            return RolloutOutput(frames={v: z[f"frames/{v}"] for v in views},
                                 progress=z["progress"] if "progress" in z.files else None)
    except (OSError, ValueError, KeyError):
        return None


def write(path: Path, output: RolloutOutput) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"frames/{v}": f for v, f in output.frames.items()}
    if output.progress is not None:
        arrays["progress"] = np.asarray(output.progress)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)

"""Checkpoints of trained modules as safetensors + JSON (never pickles: a pickle runs code on load), the one
implementation every trainable adapter uses: ``<stem>.safetensors`` (a module's weights), ``<stem>.optim.safetensors`` (its AdamW
state), ``<stem>.json`` (meta: config and progress, with the training ``step``).

Writes are atomic (temporary file, then rename) and the JSON is renamed last, so a killed run leaves the last
good checkpoint; both safetensors carry the step in their metadata, so a kill between two renames (weights of
one step beside the meta of another) is found on load instead of being resumed from. Every fault — a missing,
unreadable or interrupted checkpoint, weights that do not fit the module — is a ``CheckpointError`` naming the
file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from harness.errors import CheckpointError


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a temporary name beside ``path``, then rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def write_json(path: Path, doc: dict) -> None:
    body = json.dumps(doc, indent=1, default=float) + "\n"
    atomic_write(path, lambda p: p.write_text(body))


def _files(directory: Path, stem: str) -> tuple[Path, Path, Path]:
    """(meta JSON, weights, optimizer state) of checkpoint ``stem`` in ``directory``."""
    return directory / f"{stem}.json", directory / f"{stem}.safetensors", directory / f"{stem}.optim.safetensors"


def save_checkpoint(directory: Path, stem: str, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                    meta: dict, step: int) -> None:
    """Write ``model``'s weights, ``optimizer``'s state (when given) and ``{**meta, "step": step}``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta_file, weights, optim = _files(directory, stem)
    tag = {"step": str(int(step))}
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    atomic_write(weights, lambda p: save_file(state, str(p), metadata=tag))
    opt_meta = {}
    if optimizer is not None:
        sd = optimizer.state_dict()
        # AdamW state as "<parameter index>.<exp_avg|exp_avg_sq|step>" tensors; the index is the parameter's
        # place in the optimizer's groups, as torch numbers it, so parameters without state keep their place
        tensors = {f"{i}.{k}": torch.as_tensor(v).detach().cpu().contiguous()
                   for i, s in sd["state"].items() for k, v in s.items()}
        atomic_write(optim, lambda p: save_file(tensors, str(p), metadata=tag))
        opt_meta = {"param_groups": [{k: v for k, v in g.items() if k != "params"} for g in sd["param_groups"]]}
    write_json(meta_file, {**meta, "step": int(step), "optimizer": opt_meta})


def exists(directory: Path, stem: str) -> bool:
    meta_file, weights, _ = _files(Path(directory), stem)
    return meta_file.is_file() and weights.is_file()


def read_meta(directory: Path, stem: str) -> dict:
    """The meta JSON of checkpoint ``stem`` (to build the module before its weights are loaded)."""
    meta_file, weights, _ = _files(Path(directory), stem)
    for path in (meta_file, weights):
        if not path.is_file():
            raise CheckpointError(f"{path}: missing; expected a checkpoint {stem!r} (its .json and .safetensors) "
                                  f"in {directory}")
    try:
        meta = json.loads(meta_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{meta_file}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{meta_file}: expected a JSON object, got {type(meta).__name__}")
    return meta


def _tensors(path: Path, meta: dict, meta_file: Path) -> dict[str, torch.Tensor]:
    """A safetensors file's tensors, refused when unreadable or saved at another step than its meta's."""
    try:
        with safe_open(str(path), "pt") as f:
            saved = (f.metadata() or {}).get("step")
        tensors = load_file(str(path))
    except (SafetensorError, OSError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors file ({e})") from None
    # files written before the step was recorded carry none: nothing to compare
    if saved is not None and "step" in meta and saved != str(meta["step"]):
        raise CheckpointError(f"{path}: saved at step {saved}, but {meta_file.name} is at step {meta['step']} (a save "
                              f"was interrupted); delete {path.parent} to train again")
    return tensors


def load_checkpoint(directory: Path, stem: str, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None = None) -> dict:
    """Load what ``save_checkpoint`` wrote into ``model`` (and ``optimizer``, whose state must be there when
    given); returns the meta dict."""
    directory = Path(directory)
    meta = read_meta(directory, stem)
    meta_file, weights, optim = _files(directory, stem)
    try:
        model.load_state_dict(_tensors(weights, meta, meta_file))
    except RuntimeError as e:  # missing, unexpected or mis-shaped parameters
        raise CheckpointError(f"{weights}: does not fit this {type(model).__name__} ({e})") from None
    if optimizer is None:
        return meta
    if not optim.is_file():
        raise CheckpointError(f"{optim}: missing; the optimizer state is needed to resume training from {directory}")
    sd, state = optimizer.state_dict(), {}
    for key, v in _tensors(optim, meta, meta_file).items():
        i, k = key.split(".", 1)
        state.setdefault(int(i), {})[k] = v
    for g, saved in zip(sd["param_groups"], meta.get("optimizer", {}).get("param_groups", [])):
        g.update({k: v for k, v in saved.items() if k in g})
    try:
        optimizer.load_state_dict({**sd, "state": state})
    except (RuntimeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{optim}: does not fit this optimizer ({e})") from None
    return meta

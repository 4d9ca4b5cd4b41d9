"""Checkpoints as safetensors + JSON (brief: never pickles): a module's weights, its AdamW state, a JSON of
config and progress. Writes are atomic (temporary file, then rename), so a killed run leaves the last good one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_checkpoint(directory: Path, stem: str, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None,
                    meta: dict) -> None:
    """``<stem>.safetensors`` (weights), ``<stem>.optim.safetensors`` (AdamW moments), ``<stem>.json`` (meta)."""
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    _atomic(directory / f"{stem}.safetensors", lambda p: save_file(state, str(p)))
    opt_meta = {}
    if optimizer is not None:
        tensors = {}
        for i, (_, s) in enumerate(sorted(optimizer.state_dict()["state"].items())):
            for k, v in s.items():
                if torch.is_tensor(v):
                    tensors[f"{i}.{k}"] = v.detach().cpu().contiguous().clone().reshape(v.shape)
        _atomic(directory / f"{stem}.optim.safetensors", lambda p: save_file(tensors, str(p)))
        opt_meta = {"param_groups": [{k: v for k, v in g.items() if k != "params"}
                                     for g in optimizer.state_dict()["param_groups"]]}
    body = json.dumps({**meta, "optimizer": opt_meta}, indent=1, default=float)
    _atomic(directory / f"{stem}.json", lambda p: p.write_text(body + "\n"))


def load_checkpoint(directory: Path, stem: str, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None = None) -> dict:
    """Load what ``save_checkpoint`` wrote; returns the meta dict."""
    meta = json.loads((directory / f"{stem}.json").read_text())
    model.load_state_dict(load_file(str(directory / f"{stem}.safetensors")))
    opt_file = directory / f"{stem}.optim.safetensors"
    if optimizer is not None and opt_file.exists():
        tensors = load_file(str(opt_file))
        sd = optimizer.state_dict()
        params = [p for g in sd["param_groups"] for p in g["params"]]
        state = {}
        for i, pid in enumerate(params):
            s = {k.split(".", 1)[1]: v for k, v in tensors.items() if k.split(".", 1)[0] == str(i)}
            if s:
                state[pid] = s
        sd["state"] = state
        for g, saved in zip(sd["param_groups"], meta.get("optimizer", {}).get("param_groups", [])):
            g.update({k: v for k, v in saved.items() if k in g})
        optimizer.load_state_dict(sd)
    return meta


def exists(directory: Path, stem: str) -> bool:
    return (directory / f"{stem}.json").exists() and (directory / f"{stem}.safetensors").exists()

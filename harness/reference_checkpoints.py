"""Reference checkpoints shipped in the repository, so a fresh machine shows the learned models at once.

``adapters/reference_checkpoints/<model>/<profile>-<dataset hash>/`` holds a finished checkpoint's inference
files (safetensors + JSON; no optimizer state, no token cache) and ``provenance.json``: the sha256 of every
file, the dataset hash it was trained on, the exact ``harness train`` command, the git hash, the minutes and
the machine. ``harness run`` installs it into the cache's checkpoint directory when a run needs that model on
that dataset under that profile and the cache has none — after checking every hash — and says so; on any
other dataset it is not used (the message names both hashes) and the model is trained as before.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from harness.data.shards import sha256_file as sha256  # the one file digest of the harness
from harness.errors import CheckpointError

PROVENANCE = "provenance.json"
#: files of a training directory that inference does not read, never shipped
NOT_SHIPPED = ("*.optim.safetensors", "token_cache.npz", "latent_cache.npz", "*.tmp*", "complete.json")


def reference_root() -> Path:
    # the adapters package sits beside harness (a checkout, or site-packages); found by path, not imported, since
    # the harness reaches world models only through the registry
    return Path(__file__).resolve().parent.parent / "adapters" / "reference_checkpoints"


def reference_dir(model: str, profile: str, dataset_hash: str) -> Path:
    return reference_root() / model / f"{profile}-{dataset_hash}"


def shipped_for(model: str, profile: str) -> list[Path]:
    """Every shipped checkpoint of ``model`` under ``profile`` (any dataset)."""
    d = reference_root() / model
    return sorted(p for p in d.glob(f"{profile}-*") if (p / PROVENANCE).exists()) if d.is_dir() else []


def read_provenance(directory: Path) -> dict:
    path = Path(directory) / PROVENANCE
    try:
        prov = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; not a shipped reference checkpoint") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(prov, dict) or not isinstance(prov.get("files"), dict) or "dataset_hash" not in prov:
        raise CheckpointError(f"{path}: expected an object with 'files' (name -> sha256) and 'dataset_hash'")
    return prov


def verify(directory: Path, dataset_hash: str | None = None) -> dict:
    """The provenance of a shipped checkpoint after checking it: every listed file present with its sha256,
    no unlisted file, and (given ``dataset_hash``) trained on that dataset. Raises ``CheckpointError`` naming
    the file or both hashes."""
    directory = Path(directory)
    prov = read_provenance(directory)
    if dataset_hash is not None and prov["dataset_hash"] != dataset_hash:
        raise CheckpointError(f"{directory}: this reference checkpoint was trained on dataset {prov['dataset_hash']}, "
                              f"not on this run's dataset {dataset_hash}; it cannot stand for a model of another "
                              "dataset (train one: harness train)")
    for name, digest in prov["files"].items():
        f = directory / name
        if not f.is_file():
            raise CheckpointError(f"{f}: listed in {PROVENANCE} but missing")
        found = sha256(f)
        if found != digest:
            raise CheckpointError(f"{f}: sha256 {found[:12]}… differs from {digest[:12]}… in {PROVENANCE} "
                                  "(altered or truncated)")
    listed = set(prov["files"]) | {PROVENANCE}
    extra = sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file()
                   and str(p.relative_to(directory)) not in listed)
    if extra:
        raise CheckpointError(f"{directory}: files not in {PROVENANCE}: {', '.join(extra)}")
    return prov


def install(model: str, profile: str, dataset_hash: str, dest: Path) -> dict | None:
    """Copy the shipped checkpoint of (model, profile, dataset) into ``dest`` after verifying it; return its
    provenance, or None when none is shipped for this dataset. ``dest`` then holds a finished checkpoint
    (``complete.json`` says where it came from)."""
    from harness.training import COMPLETE

    src = reference_dir(model, profile, dataset_hash)
    if not (src / PROVENANCE).exists():
        return None
    prov = verify(src, dataset_hash)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in prov["files"]:
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / name, dest / name)
    summary = {"model": model, "profile": profile, "dataset_hash": dataset_hash,
               "source": f"shipped reference checkpoint {src}", "provenance": prov}
    tmp = dest / (COMPLETE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(dest / COMPLETE)
    return prov


def ship(checkpoint: Path, model: str, profile: str, dataset_hash: str, about: dict) -> Path:
    """Copy a finished training directory's inference files into the repository's reference folder and write
    its ``provenance.json`` (``about``: command, git hash, minutes, machine, ...). Returns the new directory."""
    checkpoint = Path(checkpoint)
    dest = reference_dir(model, profile, dataset_hash)
    if dest.exists():
        shutil.rmtree(dest)
    files = {}
    for f in sorted(checkpoint.rglob("*")):
        rel = f.relative_to(checkpoint)
        if not f.is_file() or any(rel.match(p) or f.match(p) for p in NOT_SHIPPED):
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest / rel)
        files[str(rel)] = sha256(dest / rel)
    prov = {"model": model, "profile": profile, "dataset_hash": dataset_hash, **about, "files": files,
            "bytes": sum((dest / n).stat().st_size for n in files)}
    (dest / PROVENANCE).write_text(json.dumps(prov, indent=1) + "\n")
    return dest


def use_shipped(model: str, profile: str, dataset_hash: str, dest: Path, say=print) -> bool:
    """Install the shipped checkpoint for this dataset into ``dest`` when there is one (saying which, and its
    provenance); when only checkpoints of other datasets are shipped, say why none is used. True if installed."""
    prov = install(model, profile, dataset_hash, dest)
    if prov is not None:
        say(f"{model}: using the shipped reference checkpoint for profile {profile} and dataset {dataset_hash} "
            f"(trained by `{prov.get('command', '?')}` in {prov.get('minutes', '?')} min on {prov.get('machine', '?')}, "
            f"git {str(prov.get('git_hash', '?'))[:10]}; sha256 of every file checked)")
        return True
    others = [p.name.split("-", 1)[1] for p in shipped_for(model, profile)]
    if others:
        say(f"{model}: the shipped {profile} checkpoint was trained on dataset {', '.join(others)}, this run's dataset "
            f"is {dataset_hash}: not used")
    return False

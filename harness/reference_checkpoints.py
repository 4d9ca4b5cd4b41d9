"""Reference checkpoints shipped in the repository, so a fresh machine shows the learned models at once.

``adapters/reference_checkpoints/<model>/<profile>-<recipe hash>/`` holds a finished checkpoint's inference
files (safetensors + JSON; no optimizer state, no token cache) and ``provenance.json``: the sha256 of every
file, the dataset recipe it was trained on and that dataset's content hash, the exact ``harness train`` command,
the git hash, the minutes and the machine. ``harness run`` installs it into the cache's checkpoint directory when a
run needs that model on a dataset of that recipe under that profile and the cache has none — after checking every
hash — and says so; on a dataset of any other recipe it is not used (the message names both) and the model is
trained as before.

Checkpoints are matched by *recipe*, which is the same on every machine, not by content, which is what one machine
generated (``harness.data.identity``). ``datasets/<profile>-<recipe hash>-<content hash>.json`` is the content
record of a dataset shipped checkpoints were trained on (every episode's array digests; each provenance names
its own): ``content_check`` compares this machine's dataset with every record of its recipe, naming the models
trained on each, and every run records and says the result.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from harness.data.shards import sha256_file as sha256  # the one file digest of the harness
from harness.errors import CheckpointError

PROVENANCE = "provenance.json"
#: the folder (beside the models' folders) of the shipped checkpoints' dataset content records
DATASET_RECORDS = "datasets"
#: files of a training directory that inference does not read, never shipped
NOT_SHIPPED = ("*.optim.safetensors", "token_cache.npz", "latent_cache.npz", "*.tmp*", "complete.json")


def reference_root() -> Path:
    # the adapters package sits beside harness (a checkout, or site-packages); found by path, not imported, since
    # the harness reaches world models only through the registry
    return Path(__file__).resolve().parent.parent / "adapters" / "reference_checkpoints"


def reference_dir(model: str, profile: str, recipe_hash: str) -> Path:
    return reference_root() / model / f"{profile}-{recipe_hash}"


def is_shipped(model: str, profile: str, recipe_hash: str) -> bool:
    """Whether the repository ships a checkpoint of ``model`` for this profile and dataset recipe."""
    return (reference_dir(model, profile, recipe_hash) / PROVENANCE).exists()


def dataset_record_path(profile: str, recipe_hash: str, content_hash: str) -> Path:
    return reference_root() / DATASET_RECORDS / f"{profile}-{recipe_hash}-{content_hash}.json"


def _checked_record(path: Path, recipe_hash: str) -> dict:
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from None
    if record.get("recipe_hash") != recipe_hash or not isinstance(record.get("episodes"), dict):
        raise CheckpointError(f"{path}: expected recipe_hash {recipe_hash} and 'episodes' (id -> array digests)")
    return record


def read_dataset_record(profile: str, recipe_hash: str, content_hash: str) -> dict | None:
    """The content record of a dataset of this recipe that shipped ``profile`` checkpoints were trained on."""
    path = dataset_record_path(profile, recipe_hash, content_hash)
    return _checked_record(path, recipe_hash) if path.exists() else None


def dataset_records(profile: str, recipe_hash: str) -> dict[str, dict]:
    """{content hash: record} of every dataset of this recipe that shipped ``profile`` checkpoints were trained
    on (one when they were all trained on one machine's dataset)."""
    d = reference_root() / DATASET_RECORDS
    out = {}
    for path in sorted(d.glob(f"{profile}-{recipe_hash}-*.json")) if d.is_dir() else []:
        record = _checked_record(path, recipe_hash)
        out[record["content_hash"]] = record
    return out


def write_dataset_record(reader, profile: str, about: dict | None = None) -> Path:
    """Record the content of ``reader``'s dataset as one that this profile's shipped checkpoints were trained on."""
    path = dataset_record_path(profile, reader.recipe_hash, reader.content_hash)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"profile": profile, "recipe_hash": reader.recipe_hash, "content_hash": reader.content_hash,
           **(about or {}), "generated_with": reader.manifest.get("versions"),
           "episode_lengths": {r.episode_id: r.length for r in reader.episodes()},
           "episode_policies": {r.episode_id: r.policy for r in reader.episodes()},
           "episodes": reader.episode_digests()}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def trained_on(profile: str, recipe_hash: str) -> dict[str, list[str]]:
    """{dataset content hash: the shipped models of this profile and recipe trained on that content}."""
    out: dict[str, list[str]] = {}
    root = reference_root()
    for prov_path in sorted(root.glob(f"*/{profile}-{recipe_hash}/{PROVENANCE}")):
        prov = read_provenance(prov_path.parent)
        out.setdefault(prov.get("dataset_content_hash", "?"), []).append(prov.get("model", prov_path.parent.parent.name))
    return out


def content_check(reader, profile: str) -> dict | None:
    """How this machine's dataset compares with each dataset of its recipe that shipped checkpoints were
    trained on (``harness.data.identity.compare_content`` per record, the models trained on each, and one
    sentence), or None when nothing is shipped for this recipe."""
    from harness.data.identity import compare_content, describe_comparison

    records = dataset_records(profile, reader.recipe_hash)
    if not records:
        return None
    models = trained_on(profile, reader.recipe_hash)
    digests = reader.episode_digests()
    per_record, parts = {}, []
    for content, record in records.items():
        comparison = compare_content(digests, record["episodes"])
        users = models.get(content, [])
        per_record[content] = {**comparison, "models": users}
        who = f" ({', '.join(users)})" if users else ""
        parts.append(describe_comparison(comparison, f"the shipping machine's dataset {content}{who}"))
    return {"shipped_content_hashes": sorted(records), "content_hash": reader.content_hash, "records": per_record,
            "identical": any(r["identical"] for r in per_record.values()), "summary": "; ".join(parts)}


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
    if not isinstance(prov, dict) or not isinstance(prov.get("files"), dict) or "recipe_hash" not in prov:
        raise CheckpointError(f"{path}: expected an object with 'files' (name -> sha256) and 'recipe_hash' (the "
                              "dataset recipe it was trained on)")
    return prov


def verify(directory: Path, recipe_hash: str | None = None) -> dict:
    """The provenance of a shipped checkpoint after checking it: every listed file present with its sha256,
    no unlisted file, and (given ``recipe_hash``) trained on a dataset of that recipe. Raises ``CheckpointError``
    naming the file or both hashes."""
    directory = Path(directory)
    prov = read_provenance(directory)
    if recipe_hash is not None and prov["recipe_hash"] != recipe_hash:
        raise CheckpointError(f"{directory}: this reference checkpoint was trained on a dataset of recipe "
                              f"{prov['recipe_hash']}, not of this run's recipe {recipe_hash}; it cannot stand for a "
                              "model of another dataset (train one: harness train)")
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


def install(model: str, profile: str, recipe_hash: str, dest: Path) -> dict | None:
    """Copy the shipped checkpoint of (model, profile, dataset) into ``dest`` after verifying it; return its
    provenance, or None when none is shipped for this dataset. ``dest`` then holds a finished checkpoint
    (``complete.json`` says where it came from)."""
    from harness.training import COMPLETE

    if not is_shipped(model, profile, recipe_hash):
        return None
    src = reference_dir(model, profile, recipe_hash)
    prov = verify(src, recipe_hash)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in prov["files"]:
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / name, dest / name)
    summary = {"model": model, "profile": profile, "recipe_hash": recipe_hash,
               "source": f"shipped reference checkpoint {src}", "provenance": prov}
    tmp = dest / (COMPLETE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(dest / COMPLETE)
    return prov


def ship(checkpoint: Path, model: str, profile: str, reader, about: dict) -> Path:
    """Copy a finished training directory's inference files into the repository's reference folder and write
    its ``provenance.json`` (``about``: command, git hash, minutes, machine, ...) and the content record of the
    dataset it was trained on (``reader``'s). Returns the new directory."""
    checkpoint = Path(checkpoint)
    recipe_hash = reader.recipe_hash
    if read_dataset_record(profile, recipe_hash, reader.content_hash) is None:
        write_dataset_record(reader, profile)
    dest = reference_dir(model, profile, recipe_hash)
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
    prov = {"model": model, "profile": profile, "recipe_hash": recipe_hash, "dataset_content_hash": reader.content_hash,
            "dataset_record": str(dataset_record_path(profile, recipe_hash, reader.content_hash)
                                  .relative_to(reference_root())),
            **about, "files": files,
            "bytes": sum((dest / n).stat().st_size for n in files)}
    (dest / PROVENANCE).write_text(json.dumps(prov, indent=1) + "\n")
    return dest


def use_shipped(model: str, profile: str, recipe_hash: str, dest: Path, say=print) -> bool:
    """Install the shipped checkpoint for this dataset into ``dest`` when there is one (saying which, and its
    provenance); when only checkpoints of other datasets are shipped, say why none is used. True if installed."""
    prov = install(model, profile, recipe_hash, dest)
    if prov is not None:
        say(f"{model}: using the shipped reference checkpoint for profile {profile} and dataset recipe {recipe_hash} "
            f"(trained by `{prov.get('command', '?')}` in {prov.get('minutes', '?')} min on {prov.get('machine', '?')}, "
            f"git {str(prov.get('git_hash', '?'))[:10]}; sha256 of every file checked)")
        return True
    others = [p.name.split("-", 1)[1] for p in shipped_for(model, profile)]
    if others:
        say(f"{model}: the shipped {profile} checkpoint was trained on a dataset of recipe {', '.join(others)}, this "
            f"run's dataset is of recipe {recipe_hash}: not used")
    return False

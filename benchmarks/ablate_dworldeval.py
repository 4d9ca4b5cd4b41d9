"""One ablation variant of dWorldEval: the quick profile's transformer with some config values changed.

    .venv/bin/python benchmarks/ablate_dworldeval.py --name NAME [--set key=value ...] [--seconds S]
        [--base DIR] [--dataset DIR] [--history-view corner]

Only the transformer is trained. The image tokenizer, the token cache and the text tokenizer come from a
finished training directory (``--base``, default ``$HARNESS_CACHE/ablation/base``), hard-linked (copied where
links cannot be made) into ``$HARNESS_CACHE/ablation/NAME``; the FAST tokenizer is refitted per variant (it is
cheap, and the token cache holds the raw actions). The config is the quick profile's ``[models.dworldeval]``
table with the ``--set`` overrides, each typed by its ``DWorldEvalConfig`` field (bool: true/false; tuple:
comma-separated); an unknown key, or one that shapes what is taken from the base (the image tokenizer's keys,
``history_resolution``), is refused by name. Training runs on the quick Meta-World dataset (``--dataset``),
resumes when the script is run again with the same name and overrides (``--seconds`` may grow), and the
variant's action diagnostic curve (docs/dworldeval.md) is its main result.

Writes ``benchmarks/results/dworldeval_ablation/NAME.json``: the overrides, the config, the diagnostic curve,
the final validation, steps, seconds, the git commit and the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
import typing
from pathlib import Path

from adapters.dworldeval.config import DWorldEvalConfig
from harness.config import load_profile
from harness.errors import CheckpointError, ConfigError, close_matches
from harness.paths import default_cache, default_dataset_dir

PROFILE = "quick"
ABLATION = "ablation"
# what a variant takes from the base directory, unchanged (train() skips a stage whose output exists)
SHARED = ("image_tokenizer", "token_cache.npz", "text_tokenizer.json")
# keys that shape the shared files: a variant cannot change them without another base
BASE_KEYS = ("tokenizer_channels", "tokenizer_res_blocks", "lfq_bits", "tokenizer_steps", "tokenizer_batch_size",
             "tokenizer_lr", "tokenizer_entropy_weight", "tokenizer_seconds", "history_resolution")
RESULTS = Path(__file__).resolve().parent / "results" / "dworldeval_ablation"
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def parse_value(key: str, text: str, hint):
    """``text`` as a value of the field type ``hint`` (bool, int, float, str or tuple[int, ...])."""
    def bad(want: str):
        return ConfigError(f"--set {key}={text}: {key} is {want}, got {text!r}")

    if hint is bool:
        low = text.strip().lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise bad("a bool (true or false)")
    if typing.get_origin(hint) is tuple:
        try:
            return tuple(int(v) for v in text.split(","))
        except ValueError:
            raise bad("a list of ints (comma-separated)") from None
    if hint in (int, float):
        try:
            return hint(text)
        except ValueError:
            raise bad(f"{'an int' if hint is int else 'a float'}") from None
    if hint is str:
        return text
    raise bad(f"of type {hint}, which --set cannot parse")


def parse_overrides(pairs: list[str]) -> dict:
    """``["key=value", ...]`` -> {key: typed value}; unknown keys and keys of the base are refused by name."""
    hints = typing.get_type_hints(DWorldEvalConfig)
    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {pair!r}: expected key=value")
        if key not in hints:
            raise ConfigError(f"--set {pair}: unknown key {key!r} of [models.dworldeval].{close_matches(key, hints)}")
        if key in BASE_KEYS:
            raise ConfigError(f"--set {pair}: {key} shapes the image tokenizer or token cache taken from the base "
                              f"directory; train another base to change it")
        if key in out:
            raise ConfigError(f"--set {pair}: {key} is set twice")
        out[key] = parse_value(key, text.strip(), hints[key])
    return out


def variant_config(overrides: dict, seconds: float | None = None) -> DWorldEvalConfig:
    """The quick profile's ``[models.dworldeval]`` config with ``overrides`` (checked by the config itself)."""
    cfg = dataclasses.replace(load_profile(PROFILE).model_config("dworldeval"), **overrides)
    return dataclasses.replace(cfg, seconds=float(seconds)) if seconds is not None else cfg


def check_base(base: Path, cfg: DWorldEvalConfig) -> None:
    """Refuse a base directory without the shared files, or trained under other values of ``BASE_KEYS``."""
    missing = [n for n in (*SHARED, "image_tokenizer/image_tokenizer_summary.json", "train_config.json")
               if not (base / n).exists()]
    if missing:
        raise ConfigError(f"--base {base}: missing {', '.join(missing)}; expected a finished dworldeval training "
                          "directory (its tokenizers and token cache)")
    recorded = json.loads((base / "train_config.json").read_text())
    mine = json.loads(json.dumps(cfg.to_json()))  # as JSON reads it back (tuples become lists)
    other = [f"{k}: {recorded.get(k)!r} there, {mine[k]!r} here" for k in BASE_KEYS if recorded.get(k) != mine[k]]
    if other:
        raise ConfigError(f"--base {base}: trained under other image-tokenizer values ({'; '.join(other)})")


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed
        shutil.copy2(src, dst)


def share_base(base: Path, out: Path) -> None:
    """Hard-link ``SHARED`` from ``base`` into ``out`` (each whole or not at all: built under a temporary name).

    Links are safe: train() never writes into the files of a finished stage, and every write it makes is an
    atomic rename, which would replace a link rather than write through it into the base."""
    out.mkdir(parents=True, exist_ok=True)
    for name in SHARED:
        src, dst, tmp = base / name, out / name, out / f"{name}.linking"
        if dst.exists():
            continue
        if tmp.is_dir():
            shutil.rmtree(tmp)
        elif tmp.exists():
            tmp.unlink()
        if src.is_dir():
            shutil.copytree(src, tmp, copy_function=_link)
        else:
            _link(src, tmp)
        os.replace(tmp, dst)


def git_state() -> dict:
    root = Path(__file__).resolve().parent.parent

    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return r.stdout.strip() if r.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": git("rev-parse", "HEAD"), "dirty": None if status is None else bool(status)}


def machine() -> dict:
    import torch

    return {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "platform": platform.platform(),
            "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--name", required=True, help="the variant's name: its directory and result file")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a [models.dworldeval] value of this variant (repeatable)")
    ap.add_argument("--seconds", type=float, help="the transformer's wall-clock cap (the config's `seconds`)")
    ap.add_argument("--base", type=Path, help="a finished training directory (default $HARNESS_CACHE/ablation/base)")
    ap.add_argument("--dataset", type=Path, help="the dataset (default: the quick profile's Meta-World dataset)")
    ap.add_argument("--history-view", default="corner", help="the view of the history keyframes")
    args = ap.parse_args(argv)
    if not NAME.fullmatch(args.name) or args.name == "base":
        ap.error(f"--name {args.name!r}: expected letters, digits, '.', '_' or '-' (and not 'base')")
    base = args.base or default_cache() / ABLATION / "base"
    dataset = args.dataset or default_dataset_dir(load_profile(PROFILE).data)
    try:
        overrides = parse_overrides(args.overrides)
        cfg = variant_config(overrides, args.seconds)
        check_base(base, cfg)
    except ConfigError as e:
        ap.error(str(e))
    if not dataset.is_dir():
        ap.error(f"--dataset {dataset}: not a directory; expected a harness dataset (generate it with "
                 f"`harness data generate --profile {PROFILE}`)")

    from adapters.dworldeval.train import train

    out = default_cache() / ABLATION / args.name
    share_base(base, out)
    print(f"ablation {args.name}: {overrides or 'the quick profile as is'} -> {out}", flush=True)
    eval_chunk = load_profile(PROFILE).eval.chunk
    try:
        summary = train(cfg, dataset, out, args.history_view, resume=True, show_progress=sys.stderr.isatty(),
                        log=lambda m: print(m, flush=True), eval_chunk=eval_chunk)
    except CheckpointError as e:  # e.g. the name was used with other overrides: say so, without a traceback
        sys.exit(f"ablate_dworldeval: {e} (or give this variant another --name)")
    result = {"name": args.name, "overrides": overrides, "config": cfg.to_json(), "profile": PROFILE,
              "base": str(base), "dataset": str(dataset), "history_view": args.history_view,
              "steps": summary["transformer_steps"], "seconds": summary["transformer_seconds"],
              "stopped_by": summary["transformer_stopped_by"], "final_train_loss": summary["final_train_loss"],
              "transformer_params": summary["transformer_params"], "sequence_length": summary["sequence_length"],
              "fast_vocab_size": summary["fast_vocab_size"], "fast_max_tokens": summary["fast_max_tokens"],
              "validation": summary["validation"], "diagnostic_chunk": summary["diagnostic_chunk"],
              "diagnostic_windows": summary["diagnostic_windows"],
              "diagnostic_seconds": summary["diagnostic_seconds"], "diagnostic_curve": summary["diagnostic_curve"],
              "git": git_state(), "machine": machine(), "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{args.name}.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=1, default=float) + "\n")
    os.replace(tmp, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

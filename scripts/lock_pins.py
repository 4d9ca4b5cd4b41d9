"""Print packages of ``uv.lock`` as hash-pinned requirements, for ``pip install --require-hashes --no-deps``.

scripts/setup.sh runs this with the bare venv's Python before anything is installed, so it reads the lock with the
standard library only. Each package comes at the version the lock pins, with the sha256 of every file the lock
lists for that version. Without names: the members of the project's ``setup`` dependency group (pip, setuptools,
uv), the installers the set-up bootstraps first.

    python scripts/lock_pins.py uv.lock [NAME ...] > requirements.txt
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

PROJECT = "dworldeval-harness"
GROUP = "setup"


def pinned_requirements(lock_path: Path, names: list[str] | None = None) -> list[str]:
    lock = tomllib.loads(lock_path.read_text())
    packages = lock.get("package", [])
    root = next((p for p in packages if p.get("name") == PROJECT), None)
    if root is None:
        raise SystemExit(f"{lock_path}: no package {PROJECT!r}; not this project's lock (run: uv lock)")
    members = names or [d["name"] for d in root.get("dev-dependencies", {}).get(GROUP, [])]
    if not members:
        raise SystemExit(f"{lock_path}: the project has no {GROUP!r} dependency group; refresh the lock (uv lock)")
    lines = []
    for name in members:
        pins = [p for p in packages if p.get("name") == name]
        if len(pins) != 1:
            raise SystemExit(f"{lock_path}: expected one locked version of {name!r}, found {len(pins)}")
        pin = pins[0]
        files = list(pin.get("wheels", [])) + ([pin["sdist"]] if "sdist" in pin else [])
        hashes = [f["hash"] for f in files if "hash" in f]
        if not hashes:
            raise SystemExit(f"{lock_path}: {name}=={pin['version']} has no file hashes")
        lines.append(f"{name}=={pin['version']} " + " ".join(f"--hash={h}" for h in hashes))
    return lines


if __name__ == "__main__":
    args = sys.argv[1:]
    print("\n".join(pinned_requirements(Path(args[0] if args else "uv.lock"), args[1:])))

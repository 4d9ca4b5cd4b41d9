"""The locked environment (docs/environment.md): uv.lock agrees with pyproject.toml, and this venv is the lock's.

scripts/setup.sh installs every package from uv.lock, so a dependency changed in pyproject.toml without a new
lock would be silently ignored, and a lock refreshed without pyproject.toml would install what nobody asked for.
"""

import shutil
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
PROJECT = "dworldeval-harness"


def _asked(pyproject: dict) -> set[tuple]:
    """(name, specifier, extra or group) of every requirement pyproject.toml states."""
    project = pyproject["project"]
    out = set()
    for where, reqs in [(None, project["dependencies"]), *project["optional-dependencies"].items(),
                        *((f"group:{g}", r) for g, r in pyproject.get("dependency-groups", {}).items())]:
        for text in reqs:
            r = Requirement(text)
            out.add((canonicalize_name(r.name), str(SpecifierSet(str(r.specifier))), where))
    return out


def _locked(lock: dict) -> set[tuple]:
    """The same triples as the lock recorded them for the project (its ``package.metadata``)."""
    (root,) = [p for p in lock["package"] if p["name"] == PROJECT]
    out = set()
    for r in root["metadata"]["requires-dist"]:
        marker = r.get("marker", "")
        extra = marker.split("extra == '")[1].rstrip("'") if "extra == '" in marker else None
        out.add((canonicalize_name(r["name"]), str(SpecifierSet(r.get("specifier", ""))), extra))
    for group, reqs in root["metadata"].get("requires-dev", {}).items():
        for r in reqs:
            out.add((canonicalize_name(r["name"]), str(SpecifierSet(r.get("specifier", ""))), f"group:{group}"))
    return out


def test_the_lock_records_exactly_what_pyproject_asks_for():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    lock = tomllib.loads((ROOT / "uv.lock").read_text())
    asked, locked = _asked(pyproject), _locked(lock)
    assert asked == locked, ("pyproject.toml and uv.lock disagree; refresh the lock: .venv/bin/uv lock\n"
                             f"  in pyproject only: {sorted(asked - locked)}\n  in uv.lock only: {sorted(locked - asked)}")


def test_every_locked_package_pins_one_version_with_hashes():
    lock = tomllib.loads((ROOT / "uv.lock").read_text())
    seen: dict[str, list[str]] = {}
    for p in lock["package"]:
        seen.setdefault(p["name"], []).append(p["version"])
        if p["name"] == PROJECT:
            continue
        files = p.get("wheels", []) + ([p["sdist"]] if "sdist" in p else [])
        assert files and all(f.get("hash", "").startswith("sha256:") for f in files), p["name"]
    assert not {n: v for n, v in seen.items() if len(v) > 1}, "one version of each package for every extra"


def test_uv_agrees_that_the_lock_is_current():
    """uv's own check (offline: it reads the lock's recorded requirements, nothing from the index)."""
    uv = Path(sys.executable).parent / "uv"
    uv = str(uv) if uv.exists() else shutil.which("uv")
    if uv is None:
        pytest.skip("uv is not installed here (scripts/setup.sh installs it into the venv)")
    out = subprocess.run([uv, "lock", "--check", "--offline"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]


def test_this_environment_is_the_locks():
    """Every installed distribution the lock names is at the locked version (a venv set up by scripts/setup.sh)."""
    lock = tomllib.loads((ROOT / "uv.lock").read_text())
    pinned = {canonicalize_name(p["name"]): p["version"] for p in lock["package"] if p["name"] != PROJECT}
    installed = {canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions()}
    if "uv" not in installed:
        pytest.skip("not a venv made by scripts/setup.sh (no uv in it)")
    wrong = {n: (v, pinned[n]) for n, v in installed.items() if n in pinned and v != pinned[n]}
    assert not wrong, f"installed vs locked: {wrong}; run bash scripts/setup.sh again"


def _run_retry(tmp_path, fail_times: int, attempts: int):
    """scripts/retry.sh's ``retry`` around a command that fails its first ``fail_times`` calls (exit status 7)."""
    counter = tmp_path / "calls"
    flaky = tmp_path / "flaky.sh"
    flaky.write_text(f'n=$(cat "{counter}" 2>/dev/null || echo 0); n=$((n+1)); echo $n > "{counter}"\n'
                     f'[ "$n" -gt {fail_times} ] || exit 7\n')
    script = f'set -euo pipefail; . "{ROOT / "scripts" / "retry.sh"}"; retry {attempts} "the flaky download" -- sh "{flaky}"'
    proc = subprocess.run(["bash", "-c", script], capture_output=True, text=True,
                          env={"PATH": "/usr/bin:/bin", "HARNESS_RETRY_WAIT_S": "0"}, timeout=30)
    return proc, int(counter.read_text())


def test_setup_retries_a_step_that_fails_then_succeeds(tmp_path):
    """An interrupted download (CI once lost a 194 MB wheel at 94 MB) is run again instead of failing setup."""
    proc, calls = _run_retry(tmp_path, fail_times=2, attempts=3)
    assert proc.returncode == 0 and calls == 3, proc.stderr
    assert "the flaky download failed (exit status 7), attempt 2 of 3" in proc.stderr


def test_setup_names_the_step_that_keeps_failing(tmp_path):
    proc, calls = _run_retry(tmp_path, fail_times=5, attempts=3)
    assert proc.returncode == 7 and calls == 3
    assert "setup: error: the flaky download failed 3 times (last exit status 7" in proc.stderr


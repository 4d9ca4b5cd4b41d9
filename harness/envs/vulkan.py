"""A CPU Vulkan driver for SAPIEN (ManiSkill's renderer): Mesa's lavapipe, version 25 or newer.

SAPIEN renders through Vulkan only. On a machine without a GPU that means Mesa's software driver, lavapipe; the
one Debian 12 ships (Mesa 22.3.6) is refused ("failed to find a rendering device"), Mesa 25.0.7 from
bookworm-backports works (docs/platforms.md). SAPIEN bundles its own Vulkan loader, so only the driver (an ICD: a
shared library and its JSON manifest) is needed. ``ensure_cpu_vulkan()`` finds one, in this order:

1. ``VK_ICD_FILENAMES`` already set by the user (left alone);
2. a driver this function installed before, in ``driver_dir()`` (``<HARNESS_CACHE>/vulkan/mesa-<version>/``);
3. otherwise it downloads ``mesa-vulkan-drivers`` from bookworm-backports with apt's own tools, as the
   current user and without touching the system (private apt lists, ``apt-get download``, ``dpkg-deb -x``),
   writes the ICD manifest pointing at the unpacked library, and says so.

Then it sets ``VK_ICD_FILENAMES``. It must run before SAPIEN creates its render device. Failures raise
``PlatformUnavailable`` with the manual steps; nothing fails silently to render black frames.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from harness.errors import PlatformUnavailable
from harness.paths import default_cache

MESA_VERSION = "25.0.7-2~bpo12+1"
BACKPORTS = "deb http://deb.debian.org/debian bookworm-backports main"
_LIB = "usr/lib/x86_64-linux-gnu/libvulkan_lvp.so"


def driver_dir() -> Path:
    """``$HARNESS_VULKAN_DIR``, else ``<HARNESS_CACHE>/vulkan``, then ``mesa-<version>``."""
    base = Path(os.environ["HARNESS_VULKAN_DIR"]) if os.environ.get("HARNESS_VULKAN_DIR") else default_cache() / "vulkan"
    return base / f"mesa-{MESA_VERSION.split('-')[0]}"


def icd_manifest(root: Path) -> Path:
    return root / "lvp_icd.json"


def _manual_steps(root: Path) -> str:
    return (f"to install it by hand: add '{BACKPORTS}' to a private apt sources list, run `apt-get download "
            f"mesa-vulkan-drivers={MESA_VERSION}`, unpack it with `dpkg-deb -x <deb> {root}`, write {root}/lvp_icd.json "
            f"with library_path {root}/{_LIB}, and export VK_ICD_FILENAMES={root}/lvp_icd.json")


def _download(root: Path, say) -> None:
    if shutil.which("apt-get") is None or shutil.which("dpkg-deb") is None:
        raise PlatformUnavailable("maniskill: no CPU Vulkan driver (Mesa >= 25 lavapipe) and no apt-get/dpkg-deb to "
                                  "fetch one; " + _manual_steps(root))
    say(f"maniskill: SAPIEN needs Mesa >= 25's CPU Vulkan driver (Debian 12 ships 22.3.6, which it refuses); "
        f"fetching mesa-vulkan-drivers {MESA_VERSION} from bookworm-backports into {root} (once, ~11 MB)")
    with tempfile.TemporaryDirectory(prefix="harness-apt-") as tmp:
        t = Path(tmp)
        (t / "lists" / "partial").mkdir(parents=True)
        (t / "cache" / "archives" / "partial").mkdir(parents=True)
        (t / "sources.list").write_text(BACKPORTS + "\n")
        opts = ["-o", f"Dir::Etc::SourceList={t / 'sources.list'}", "-o", "Dir::Etc::SourceParts=/dev/null",
                "-o", f"Dir::State::Lists={t / 'lists'}", "-o", f"Dir::Cache={t / 'cache'}",
                "-o", "Debug::NoLocking=1"]
        for cmd in (["apt-get", "-qq", *opts, "update"],
                    ["apt-get", "-qq", *opts, "download", f"mesa-vulkan-drivers={MESA_VERSION}"]):
            done = subprocess.run(cmd, cwd=t, capture_output=True, text=True)
            if done.returncode != 0:
                raise PlatformUnavailable(f"maniskill: `{' '.join(cmd[:2] + cmd[-2:])}` failed ({done.stderr.strip()[-300:]}); "
                                          + _manual_steps(root))
        debs = sorted(t.glob("mesa-vulkan-drivers_*.deb"))
        if not debs:
            raise PlatformUnavailable("maniskill: apt-get download left no mesa-vulkan-drivers .deb; " + _manual_steps(root))
        staging = root.with_name(root.name + ".partial")
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        subprocess.run(["dpkg-deb", "-x", str(debs[0]), str(staging)], check=True)
        if not (staging / _LIB).exists():
            raise PlatformUnavailable(f"maniskill: {debs[0].name} has no {_LIB}; " + _manual_steps(root))
        icd = {"file_format_version": "1.0.0",
               "ICD": {"library_path": str(root / _LIB), "api_version": "1.3.0"}}
        icd_manifest(staging).write_text(json.dumps(icd, indent=1))
        shutil.rmtree(root, ignore_errors=True)
        staging.rename(root)  # complete or absent: a killed download leaves only the .partial folder


def ensure_cpu_vulkan(say=None) -> Path | None:
    """Make a CPU Vulkan driver visible to SAPIEN (see the module docstring); returns the ICD manifest used."""
    say = say or (lambda msg: print(f"harness: {msg}", file=sys.stderr))
    if os.environ.get("VK_ICD_FILENAMES"):
        return Path(os.environ["VK_ICD_FILENAMES"])
    root = driver_dir()
    if not icd_manifest(root).exists():
        _download(root, say)
    os.environ["VK_ICD_FILENAMES"] = str(icd_manifest(root))
    return icd_manifest(root)

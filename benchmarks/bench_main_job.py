"""The README's main command as a new user meets it: ``harness run --suite controllability`` in an empty cache,
every part timed from the command's own output, and Table 1 as it printed.

    .venv/bin/python benchmarks/bench_main_job.py [--label NAME] [--blas-kernel KERNEL] [--setup-seconds S]
        [--out benchmarks/results/main_job_quick.json]

- The cache (``HARNESS_CACHE``) is a new empty folder, but for the pretrained LPIPS trunk, which the set-up
  fetches (``--setup-seconds``: the set-up's measured wall time, recorded beside the run's).
- ``--blas-kernel``: run under ``OPENBLAS_CORETYPE=KERNEL``, a stand-in for another CPU.
- Parts: the dataset's generation, the set-up of the suite (LPIPS trunk, checkpoints, judge), and each model's
  rollouts and scoring, from the time stamp of the first progress line of each model to the next one's.
Results append to ``--out`` under ``--label`` (one entry per label), with Table 1 per model, the content check the run
said, and every line of the command's output that is not a progress bar.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BAR = re.compile(r"^(generate \S+|controllability · (\S+)):")


def run_timed(cmd: list[str], env: dict) -> tuple[list[tuple[float, str]], int]:
    t0 = time.perf_counter()
    lines: list[tuple[float, str]] = []
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT)
    buf = b""
    while True:
        chunk = proc.stdout.read1(4096)
        if not chunk:
            break
        buf += chunk
        *done, buf = re.split(rb"[\r\n]", buf)
        now = time.perf_counter() - t0
        lines.extend((now, x.decode(errors="replace")) for x in done if x.strip())
    if buf.strip():
        lines.append((time.perf_counter() - t0, buf.decode(errors="replace")))
    return lines, proc.wait()


def parts(lines: list[tuple[float, str]], total: float) -> dict[str, float]:
    """Seconds per part: each part starts at its first progress line and ends where the next part starts."""
    starts: list[tuple[str, float]] = []
    for t, line in lines:
        m = BAR.match(line.strip())
        if m:
            name = "dataset" if m.group(1).startswith("generate") else m.group(2)
            if not starts or starts[-1][0] != name:
                if name not in [s[0] for s in starts]:
                    starts.append((name, t))
    out = {}
    if starts and starts[0][0] == "dataset":
        out["before the dataset"] = round(starts[0][1], 1)
    elif starts:
        out["set-up of the suite"] = round(starts[0][1], 1)
    suite_line = next((t for t, line in lines if line.startswith("suite controllability:")), None)
    for i, (name, t) in enumerate(starts):
        end = starts[i + 1][1] if i + 1 < len(starts) else total
        if name == "dataset" and suite_line is not None:  # judge, checkpoints and LPIPS between the two
            out["dataset"] = round(min(end, suite_line) - t, 1)
            out["set-up of the suite (checkpoints, judge, LPIPS)"] = round(end - min(end, suite_line), 1)
        else:
            out[name] = round(end - t, 1)
    return out


def table1_of(result) -> dict:
    table = {}
    for key, m in result.models.items():
        row = {}
        for name in ("lpips_expert", "lpips_failure", "delta_lpips_expert", "delta_lpips_failure",
                     "success_accuracy_expert", "success_accuracy_failure"):
            v = m.metrics.get(name)
            if v is not None:
                row[name] = {"value": round(v.value, 4), "ci_low": round(v.ci_low, 4), "ci_high": round(v.ci_high, 4),
                             "n": v.n}
        row["success_judge"] = m.progress_judge
        table[key] = row
    return table


COLUMNS = (("lpips_expert", "LPIPS E"), ("delta_lpips_expert", "ΔLPIPS Expert"), ("delta_lpips_failure", "ΔLPIPS Failure"),
           ("success_accuracy_expert", "success acc. E"), ("success_accuracy_failure", "success acc. F"))


def write_summary(doc: dict, path: Path) -> None:
    """The runs side by side: wall time per part, then Table 1 of each."""
    lines = ["# The README's main command on a fresh machine (quick, Meta-World, lpips[alex])", "",
             "Written by `benchmarks/bench_main_job.py` from `main_job_quick.json` (every line the command printed is "
             "there). Each run: a clean clone's venv, an empty `HARNESS_CACHE` (the set-up's LPIPS trunk only), "
             "2 CPU cores.", ""]
    runs = doc["runs"]
    parts = list(dict.fromkeys(k for r in runs for k in r["parts_seconds"]))
    lines += ["## Wall time (seconds)", "", "| part | " + " | ".join(r["label"] for r in runs) + " |",
              "|---|" + "---:|" * len(runs)]
    for part in parts:
        lines.append(f"| {part} | " + " | ".join(str(r["parts_seconds"].get(part, "–")) for r in runs) + " |")
    lines.append("| **the command** | " + " | ".join(f"**{r['seconds_total']}**" if r["seconds_total"] else "–"
                                                    for r in runs) + " |")
    lines.append("| set-up (`bash scripts/setup.sh`) | " + " | ".join(str(r.get("setup_seconds") or "–") for r in runs) + " |")
    lines.append("| **set-up + command, minutes** | " + " | ".join(
        f"**{(r['seconds_total'] + r['setup_seconds']) / 60:.1f}**" if r["seconds_total"] and r.get("setup_seconds")
        else "–" for r in runs) + " |")
    lines += [""] + sorted({f"Set-up: {r['setup_note']}." for r in runs if r.get("setup_note")})
    lines += ["", "Settings: " + "; ".join(f"{r['label']}: {r.get('settings', '')}" for r in runs), ""]
    for r in runs:
        lines += [f"## Table 1 — {r['label']}", "",
                  f"Dataset recipe {r['dataset'].get('recipe_hash')}, content {r['dataset'].get('content_hash')}"
                  + (f"; {r['dataset']['content_vs_shipped']}" if r["dataset"].get("content_vs_shipped") else "")
                  + (f"; OPENBLAS_CORETYPE={r['OPENBLAS_CORETYPE']}" if r.get("OPENBLAS_CORETYPE") else "") + ".", "",
                  "| model | " + " | ".join(c for _, c in COLUMNS) + " | judge |", "|---|" + "---|" * (len(COLUMNS) + 1)]
        for key, row in r["table1"].items():
            cells = [f"{row[k]['value']:.3f} [{row[k]['ci_low']:.3f}, {row[k]['ci_high']:.3f}]" if k in row else "–"
                     for k, _ in COLUMNS]
            lines.append(f"| {key} | " + " | ".join(cells) + f" | {row.get('success_judge') or '–'} |")
        lines.append("")
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--label", default="default kernel")
    p.add_argument("--settings", default="", help="what this run's code and profile set (for the summary)")
    p.add_argument("--summary-only", action="store_true", help="only rewrite the .md summary from --out")
    p.add_argument("--blas-kernel", help="OPENBLAS_CORETYPE for the run (another CPU's kernel)")
    p.add_argument("--setup-seconds", type=float, help="the set-up's measured wall time, to record beside")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "main_job_quick.json")
    args = p.parse_args()
    if args.summary_only:
        write_summary(json.loads(args.out.read_text()), args.out.with_suffix(".md"))
        return
    from harness.paths import default_cache
    from harness.results import RunResult

    cache = Path(tempfile.mkdtemp(prefix="harness-cache-"))
    run_dir = Path(tempfile.mkdtemp(prefix="harness-run-")) / "controllability"
    lpips = default_cache() / "lpips"
    if lpips.is_dir():  # what the set-up fetched; everything else starts empty
        shutil.copytree(lpips, cache / "lpips")
    env = dict(os.environ, HARNESS_CACHE=str(cache))
    if args.blas_kernel:
        env["OPENBLAS_CORETYPE"] = args.blas_kernel
    cmd = [str(Path(sys.executable).parent / "harness"), "run", "--suite", "controllability", "--out", str(run_dir)]
    t0 = time.perf_counter()
    lines, rc = run_timed(cmd, env)
    total = time.perf_counter() - t0
    said = [line for _, line in lines if not BAR.match(line.strip())]
    if rc != 0:
        print("\n".join(said[-40:]), file=sys.stderr)
        raise SystemExit(f"the main command failed (exit {rc})")
    result = RunResult.load(run_dir / "results.json")
    table = table1_of(result)
    entry = {"label": args.label, "settings": args.settings, "command": "harness run --suite controllability (empty HARNESS_CACHE)",
             "OPENBLAS_CORETYPE": env.get("OPENBLAS_CORETYPE"), "seconds_total": round(total, 1),
             "setup_seconds": args.setup_seconds,
             "seconds_total_with_setup": round(total + args.setup_seconds, 1) if args.setup_seconds else None,
             "parts_seconds": parts(lines, total), "models": list(result.models), "skipped": result.skipped_models,
             "dataset": result.dataset, "table1": table, "git_hash": result.git_hash,
             "machine": f"{os.cpu_count()} CPU cores, {result.platform.get('machine')}",
             "output": said}
    doc = json.loads(args.out.read_text()) if args.out.exists() else {"runs": []}
    doc["runs"] = [r for r in doc["runs"] if r["label"] != args.label] + [entry]
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    write_summary(doc, args.out.with_suffix(".md"))
    print(json.dumps({k: entry[k] for k in ("label", "seconds_total", "parts_seconds", "models")}, indent=1))
    shutil.rmtree(cache, ignore_errors=True)


if __name__ == "__main__":
    main()

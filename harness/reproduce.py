"""``harness reproduce``: every suite and platform the paper's tables and figures need, then one report.

    step             suite            platforms                      regenerates
    controllability  controllability  the profile's (Meta-World)     Table 1
    consistency      consistency      the profile's                  Tables 2, 5
    shuffle          shuffle          the profile's                  Table 6, the corruption figure
    fidelity         fidelity         every platform present (--env) Table 4
    policy-eval      policy-eval      the profile's                  Figs. 5, 6
    policy-replay    policy-replay    the profile's                  the replay diagnostic (not in the paper)

Each step is an ordinary run directory under ``<out>/<step>/`` (``harness run`` could have made it), so the
whole command resumes: a finished step's run directory is resumed in seconds (nothing is recomputed), a killed
step carries on from its last record. ``<out>/reproduce.json`` records each step's status, run directory and
time as it goes: ``work_seconds``, the calls that computed the step summed (a killed call counted from its start
to the newest file it wrote), so a reproduction spread over several calls still says what each step cost. Calls
on other steps may share the folder at once (each updates the log under a lock; a step another live call is
running is left to it, and the exit status says that not every step ran); a step that fails is recorded with its error and the others still run (the exit status
says so). ``<out>/report/report.html`` then holds every step's tables, each beside its paper reference block,
and its figures, with a link to the step's full report.

The reports are built by the builders the caller passes (``build_report``, ``build_combined_report``): the
command (``harness/cli.py``) passes those of ``reports``, which the harness package does not import.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from harness.config import Profile, load_profile
from harness.errors import ConfigError


@dataclass(frozen=True)
class Step:
    name: str
    suite: str
    over_platforms: bool
    regenerates: str


STEPS = (
    Step("controllability", "controllability", False, "Table 1"),
    Step("consistency", "consistency", False, "Tables 2 and 5"),
    Step("shuffle", "shuffle", False, "Table 6 and the corruption figure"),
    Step("fidelity", "fidelity", True, "Table 4"),
    Step("policy-eval", "policy-eval", False, "Figs. 5 and 6"),
    Step("policy-replay", "policy-replay", False, "the replay diagnostic (not in the paper)"),
)
STEP_NAMES = tuple(s.name for s in STEPS)
LOG = "reproduce.json"


def reproduce(profile: str | Profile = "quick", envs: list[str] | None = None, out: str | Path | None = None,
              steps: list[str] | None = None, models: list[str] | None = None, policies: list[str] | None = None,
              executor: str = "local", address: str | None = None, workers: int | None = None,
              require_pretrained: bool = False, show_progress: bool = True, say=print,
              device: str = "auto", *, build_report: Callable[[Path], Path],
              build_combined_report: Callable[[Path, list[tuple[str, str, Path, dict]]], Path]) -> tuple[Path, bool]:
    """Run the steps (all by default) into ``out`` and build the combined report; returns (report.html, all
    steps succeeded). ``models``: the world models of every step (default: every registered model that can run
    it, as ``harness run``); ``policies``: those the policy steps rank (default: the profile's learned ones).

    ``build_report(run_dir)`` builds a step's own report once it has run (a failure fails the step; a run over
    platforms: each platform's report and the one over them); ``build_combined_report(out, steps)``, steps as
    (name, what it regenerates, run directory, its reproduce.json entry), the one report of every step
    (``reports.combined.build_combined_report``); each returns its report.html."""
    from harness.policy_eval.runner import run_policy_suite
    from harness.runner import run_over_platforms, run_suite

    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    chosen = list(steps or STEP_NAMES)
    unknown = [s for s in chosen if s not in STEP_NAMES]
    if unknown:
        raise ConfigError(f"--steps {unknown}: expected some of {', '.join(STEP_NAMES)}")
    if envs is None:
        from harness.envs import usable_platforms

        envs = prof.platform_datasets(usable_platforms())
    out = Path(out) if out is not None else Path("runs") / f"reproduce-{prof.name}"
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / LOG
    log = _read_log(log_path, prof.name)
    if log.get("profile") != prof.name:
        raise ConfigError(f"{out} holds a reproduction at profile {log.get('profile')!r}, not {prof.name!r}; "
                          "use another --out")
    ok = True
    t_all = time.time()
    for step in STEPS:
        if step.name not in chosen:
            continue
        run_dir = out / step.name
        entry = {"suite": step.suite, "regenerates": step.regenerates, "run_dir": str(run_dir),
                 "started": _now(), "started_epoch": round(time.time(), 1)}
        claimed: dict = {}

        def claim(log: dict) -> None:
            # recorded before the step runs, so that a call killed inside it leaves its start for the next call to
            # count; a step another live call is running is left to it (two calls on other steps share the folder)
            previous = log["steps"].get(step.name, {})
            if previous.get("status") == "running" and _alive(previous):
                claimed["busy"] = previous
                return
            claimed["previous"], claimed["work_before"] = previous, _work_seconds_before(previous, run_dir)
            log["steps"][step.name] = {**previous, **entry, "status": "running", **_this_process(),
                                       "work_seconds": round(claimed["work_before"], 1)}

        _update_log(log_path, prof.name, claim)
        if "busy" in claimed:
            ok = False
            say(f"reproduce: {step.name} is being run by another call (pid {claimed['busy'].get('pid')} on "
                f"{claimed['busy'].get('host')}, since {claimed['busy'].get('started')}); left to it")
            continue
        previous, work_before = claimed["previous"], claimed["work_before"]
        say(f"reproduce: {step.name} ({step.regenerates}) into {run_dir}")
        t0 = time.time()
        try:
            common = dict(profile=prof, out=run_dir, show_progress=show_progress, say=say, models=models,
                          require_pretrained=require_pretrained, device=device, executor=executor,
                          address=address, workers=workers)
            if step.over_platforms:
                run_over_platforms(step.suite, list(envs), **common)
                entry["platforms"] = list(envs)
            elif step.suite.startswith("policy-"):
                run_policy_suite(step.suite, policies=policies, **common)
            else:
                run_suite(step.suite, **common)
            build_report(run_dir)
            entry["status"] = "done"
            entry["row_seconds"] = row_seconds(run_dir)
        except Exception as e:  # noqa: BLE001 -- one step's failure is recorded; the others still run
            ok = False
            entry["status"] = "failed"
            entry["error"] = f"{type(e).__name__}: {e}"
            entry["traceback"] = traceback.format_exc(limit=8)
            say(f"reproduce: {step.name} failed: {entry['error']}")
        entry["wall_seconds"] = round(time.time() - t0, 1)
        # what the step cost: its calls summed (one that found it done costs the seconds of its resume, one that
        # added models their time, a killed one counts to its last record); the longest call beside it, as
        # earlier logs had only that
        entry["work_seconds"] = round(work_before + entry["wall_seconds"], 1)
        entry["longest_wall_seconds"] = max(entry["wall_seconds"], previous.get("longest_wall_seconds", 0.0))

        def finish(log: dict, entry=entry) -> None:
            log["steps"][step.name] = entry
            log["last_call_seconds"] = round(time.time() - t_all, 1)
            log["work_seconds"] = round(sum(step_work_seconds(e) for e in log["steps"].values()), 1)

        _update_log(log_path, prof.name, finish)
    log = _read_log(log_path, prof.name)
    html = build_combined_report(out, [(s.name, s.regenerates, out / s.name, log["steps"].get(s.name, {}))
                                       for s in STEPS if s.name in log["steps"]])
    say(f"reproduce: report {html}")
    return html, ok


def _read_log(path: Path, profile: str) -> dict:
    return json.loads(path.read_text()) if path.exists() else {"profile": profile, "steps": {}}


def _update_log(path: Path, profile: str, change: Callable[[dict], None]) -> None:
    """Apply ``change`` to the log as it is on disk now, under a lock, and write it atomically: calls running other
    steps into the same folder each keep the others' entries."""
    import fcntl

    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        log = _read_log(path, profile)
        change(log)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(log, indent=1) + "\n")
        os.replace(tmp, path)


def _this_process() -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "pid_started": _process_start(os.getpid())}


def _process_start(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, and the boot): with the pid, what tells it from a
    later process that reuses the number. None where /proc cannot say."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None
    return f"{boot}:{stat.rsplit(')', 1)[1].split()[19]}"  # field 22 of stat, counted after the command name


def _alive(entry: dict) -> bool:
    """Whether the call that marked a step running is still running: a process of this host with that pid, not
    this one (a call of this process that was interrupted), and started when the recorded one did."""
    pid = entry.get("pid")
    if entry.get("host") != socket.gethostname() or not pid or int(pid) == os.getpid():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    recorded = entry.get("pid_started")
    return recorded is None or recorded == _process_start(int(pid))


def row_seconds(run_dir: Path) -> dict[str, float]:
    """What each row of a step's run cost: seconds its rollouts took on the workers, summed (``imagine_seconds``
    of a world-model suite's results.json; a policy suite's seconds per policy times its policies, and the
    simulator arm's as ``"simulator"``: its runs' seconds as recorded when they were first run, since they are
    cached and shared by the policy steps); a run over platforms sums its platforms. Rows without a time (results
    written before times were kept) are left out."""
    import math

    from harness.results import IMAGINE_SECONDS, PLATFORMS, RunResult, platform_runs

    dirs = platform_runs(run_dir) if (run_dir / PLATFORMS).exists() else [run_dir]
    out: dict[str, float] = {}
    for d in dirs:
        if not (d / "results.json").exists():
            continue
        for key, model in RunResult.load(d).models.items():
            found = {"imagine": model.metrics.get(IMAGINE_SECONDS),
                     "policy": model.metrics.get("imagined_seconds_per_policy"),
                     "simulator": model.metrics.get("simulator_seconds_per_policy")}
            for kind, m in found.items():
                if m is None or math.isnan(m.value):
                    continue
                seconds = m.value if kind == "imagine" else m.value * m.n  # a policy suite's: a mean over policies
                if kind == "simulator":
                    out["simulator"] = seconds  # the one simulator arm every row shares
                else:
                    out[key] = out.get(key, 0.0) + seconds
    return {k: round(v, 1) for k, v in out.items()}


def step_work_seconds(entry: dict) -> float:
    """A step's cost in a reproduce.json entry: its calls summed, or (a log written before that was kept) its
    longest call."""
    return float(entry.get("work_seconds", entry.get("longest_wall_seconds", 0.0)))


def _work_seconds_before(previous: dict, run_dir: Path) -> float:
    """The work recorded for a step before this call. A call killed inside the step left it "running": its time
    counts from its start to the newest file it wrote in the run directory (its last record)."""
    if not previous:
        return 0.0
    if previous.get("status") != "running":
        return step_work_seconds(previous)
    started = float(previous.get("started_epoch", 0.0))
    newest = max((p.stat().st_mtime for p in run_dir.rglob("*") if p.is_file()), default=started)
    return float(previous.get("work_seconds", 0.0)) + max(0.0, newest - started)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")

"""``harness reproduce``: steps into one folder, each step's time and status recorded, one combined report; a
failing step does not stop the others, and a second call resumes instead of recomputing."""

from __future__ import annotations

import json

import pytest

from harness.errors import ConfigError
from reports import build_report
from reports.combined import build_combined_report

BUILDERS = dict(build_report=build_report, build_combined_report=build_combined_report)  # as the CLI passes them


def test_reproduce_runs_steps_records_them_and_builds_one_report(tmp_path):
    from harness.reproduce import reproduce

    out = tmp_path / "repro"
    said = []
    html, ok = reproduce("smoke", out=out, steps=["controllability", "policy-eval", "policy-replay"],
                         models=["oracle", "copy-last"], policies=["expert", "stall"], show_progress=False,
                         say=said.append, **BUILDERS)
    # policy-eval cannot rank state-based policies: that step fails and says why; the others still run
    assert not ok
    log = json.loads((out / "reproduce.json").read_text())
    assert log["steps"]["policy-eval"]["status"] == "failed"
    assert "cannot act on imagined frames" in log["steps"]["policy-eval"]["error"]
    for step in ("controllability", "policy-replay"):
        assert log["steps"][step]["status"] == "done"
        assert log["steps"][step]["wall_seconds"] > 0
        assert (out / step / "results.json").exists()
    # what each row cost in each step: the seconds its rollouts took on the workers, kept in results.json and log
    from harness.results import RunResult

    result = RunResult.load(out / "controllability")
    records = [json.loads(line) for line in (out / "controllability" / "episodes.jsonl").read_text().splitlines()]
    for key in ("oracle", "copy-last"):
        cost = result.models[key].metrics["imagine_seconds"]
        own = [r["seconds"] for r in records if r["model"] == key]
        assert cost.n == cost.labels["rollouts"] == len(own) > 0
        assert cost.value == pytest.approx(sum(own))
        assert log["steps"]["controllability"]["row_seconds"][key] == pytest.approx(sum(own), abs=0.06)
    # the oracle's rollouts (simulated, or read back from the rollout cache) take time; the log rounds to 0.1 s
    assert result.models["oracle"].metrics["imagine_seconds"].value >= 0
    replay_cost = log["steps"]["policy-replay"]["row_seconds"]
    assert set(replay_cost) == {"oracle", "copy-last", "simulator"} and replay_cost["simulator"] > 0
    page = html.read_text()
    assert "Table 1" in page and "policy-replay" in page and "This step failed" in page
    assert "What each row cost" in page and "| simulator |" in (html.parent / "report.md").read_text()
    assert "controllability/report/report.html" in page  # each step's full report is linked
    assert (html.parent / "report.md").exists()

    # again: the finished steps resume (nothing recomputed) and keep their longest measured time
    first = log["steps"]["controllability"]["longest_wall_seconds"]
    reproduce("smoke", out=out, steps=["controllability"], models=["oracle", "copy-last"], show_progress=False,
              say=said.append, **BUILDERS)
    log2 = json.loads((out / "reproduce.json").read_text())
    assert log2["steps"]["controllability"]["status"] == "done"
    assert log2["steps"]["controllability"]["longest_wall_seconds"] == first
    assert log2["steps"]["controllability"]["wall_seconds"] < first
    # the step's cost: its calls summed (the second one only resumed, in seconds)
    assert log2["steps"]["controllability"]["work_seconds"] == pytest.approx(
        log["steps"]["controllability"]["work_seconds"] + log2["steps"]["controllability"]["wall_seconds"], abs=0.2)
    assert log2["work_seconds"] == pytest.approx(sum(e["work_seconds"] for e in log2["steps"].values()), abs=0.2)


def test_a_killed_step_counts_to_its_last_record(tmp_path):
    """A call killed inside a step leaves it "running"; the next call adds the killed call's time, from its start
    to the newest file it wrote, to what the step cost."""
    import os
    import time

    from harness.reproduce import _work_seconds_before

    run_dir = tmp_path / "shuffle"
    run_dir.mkdir()
    record = run_dir / "episodes.jsonl"
    record.write_text("{}\n")
    started = time.time() - 600
    os.utime(record, (started + 420, started + 420))  # its last record, 7 min after the killed call began
    killed = {"status": "running", "started_epoch": started, "work_seconds": 100.0}
    assert _work_seconds_before(killed, run_dir) == pytest.approx(520.0, abs=0.01)
    assert _work_seconds_before({"status": "done", "work_seconds": 30.0}, run_dir) == 30.0
    assert _work_seconds_before({"status": "done", "longest_wall_seconds": 12.0}, run_dir) == 12.0  # an older log
    assert _work_seconds_before({}, run_dir) == 0.0


def test_reproduce_refuses_unknown_steps_and_another_profile(tmp_path):
    from harness.reproduce import reproduce

    with pytest.raises(ConfigError, match="--steps"):
        reproduce("smoke", out=tmp_path, steps=["tables"], say=lambda *_: None, **BUILDERS)
    (tmp_path / "reproduce.json").write_text(json.dumps({"profile": "quick", "steps": {}}))
    with pytest.raises(ConfigError, match="profile 'quick'"):
        reproduce("smoke", out=tmp_path, steps=["controllability"], say=lambda *_: None, **BUILDERS)


def test_a_step_another_live_call_runs_is_left_to_it(tmp_path):
    """Calls on other steps share the folder; a step marked running by another live process is not run twice,
    and a step whose call has died, or was this process's own interrupted call, counts as killed."""
    import os
    import socket
    import subprocess
    import sys

    from harness.reproduce import _alive, _process_start, reproduce

    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = {"status": "running", "pid": other.pid, "host": socket.gethostname(), "started": "now",
                "pid_started": _process_start(other.pid)}
        (tmp_path / "reproduce.json").write_text(json.dumps({"profile": "smoke", "steps": {"controllability": live}}))
        said = []
        _, ok = reproduce("smoke", out=tmp_path, steps=["controllability"], models=["oracle"], show_progress=False,
                          say=said.append, **BUILDERS)
        assert not ok and "being run by another call" in said[0]
        assert json.loads((tmp_path / "reproduce.json").read_text())["steps"]["controllability"] == live
        assert not (tmp_path / "controllability").exists()
        assert _alive(live)
        assert not _alive({**live, "pid_started": "another boot:1"})  # the number reused by a later process
        assert not _alive({**live, "host": "another-host"})
        assert not _alive({**live, "pid": os.getpid()})  # this process's own interrupted call
    finally:
        other.kill()
        other.wait()
    assert not _alive(live)  # it has died

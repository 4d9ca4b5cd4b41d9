"""``harness plan``: the paper profile's stages, measured on the meta device, fit one 80 GB GPU and a 128 GB host,
and the wall-clock caps are the profile's."""

from __future__ import annotations

import json
import math

from harness.cli import main
from harness.config import load_profile


def test_paper_plan_fits_one_80gb_gpu_and_a_128gb_host(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", "--profile", "paper", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    stages = {s["stage"]: s for s in doc["stages"]}
    measured = [s for s in stages.values() if not math.isnan(s["activations_gb"])]
    assert len(measured) >= 6 and all(0 < s["gpu_gb"] < 80 for s in measured)
    assert all(s["host_gb"] < 128 for s in stages.values() if not math.isnan(s["host_gb"]))
    # without activation checkpointing WorldGym's activations alone would not fit (the note keeps the figure)
    assert "activation checkpointing" in stages["worldgym: denoiser"]["note"]
    prof = load_profile("paper")
    dw = prof.model_config("dworldeval")
    assert stages["dworldeval: transformer"]["seconds_cap"] == dw.seconds
    assert abs(doc["wall_clock_cap_hours"] * 3600 - sum(s["seconds_cap"] for s in stages.values())) < 36
    assert "| worldgym: denoiser |" in capsys.readouterr().out

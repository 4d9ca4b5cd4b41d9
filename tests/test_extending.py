"""Extending the harness without touching it: third-party adapter and suite packages, a trainable adapter."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from harness.data.reader import DatasetReader
from harness.models import ADAPTERS
from harness.results import RunResult
from harness.runner import run_suite
from harness.training import COMPLETE
from harness.world_model import Capabilities, LoadContext, Prediction, WorldModel
from reports import build_report

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def test_third_party_adapter_found_through_entry_point(tmp_path, suite_dataset):
    """pip-install the README's example package into a temporary target; `harness` finds it and runs it."""
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(ROOT / "examples" / "my_world_model")], check=True,
                   capture_output=True)
    env = {**os.environ, "PYTHONPATH": str(target)}
    harness = [sys.executable, "-m", "harness.cli"]
    listed = subprocess.run(harness + ["models"], env=env, capture_output=True, text=True, check=True).stdout
    assert "my-world-model" in listed and "entry point of my-world-model" in listed
    out = tmp_path / "run"
    proc = subprocess.run(harness + ["run", "--suite", "controllability", "--models", "my-world-model,copy-last",
                                     "--profile", "smoke", "--dataset", str(suite_dataset), "--out", str(out),
                                     "--no-report", "--quiet"], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = RunResult.load(out)
    assert res.models["my-world-model"].metrics["delta_lpips_expert"].n > 0
    # without the package on the path the name is unknown, with a clear message
    proc = subprocess.run(harness + ["run", "--suite", "controllability", "--models", "my-world-model",
                                     "--profile", "smoke", "--dataset", str(suite_dataset), "--out",
                                     str(tmp_path / "r2"), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 2 and "Unknown world model 'my-world-model'" in proc.stderr


def test_third_party_suite_found_through_entry_point(tmp_path, suite_dataset):
    """pip-install the example suite package: `harness` lists and runs it, results.json names it, and the report
    holds the table the suite's own builder makes; without the package its results.json is refused by name."""
    import shutil

    target, source = tmp_path / "site", tmp_path / "my_suite"  # a copy: the build leaves nothing in examples/
    shutil.copytree(ROOT / "examples" / "my_suite", source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(source)], check=True, capture_output=True)
    env = {**os.environ, "PYTHONPATH": str(target)}
    harness = [sys.executable, "-m", "harness.cli"]
    listed = subprocess.run(harness + ["suites"], env=env, capture_output=True, text=True, check=True).stdout
    assert "final-frame" in listed and "entry point of my-suite" in listed and "controllability" in listed
    out = tmp_path / "run"
    proc = subprocess.run(harness + ["run", "--suite", "final-frame", "--models", "oracle,copy-last", "--profile",
                                     "smoke", "--dataset", str(suite_dataset), "--out", str(out), "--quiet"],
                          env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Drift at the end of an imagined rollout" in proc.stdout  # the suite's main table, on stdout
    results = json.loads((out / "results.json").read_text())
    assert results["suite"] == "final-frame"
    oracle = results["models"]["oracle"]["metrics"]["lpips_final"]
    assert oracle["value"] == 0.0 and oracle["n"] > 0 and oracle["higher_is_better"] is False
    assert results["models"]["copy-last"]["metrics"]["psnr_final"]["higher_is_better"] is True
    table = (out / "report" / "final_frame.md").read_text()
    assert "oracle" in table and "copy-last" in table and "LPIPS (↓)" in table and "PSNR (↑)" in table
    assert "final_frame" in (out / "report" / "report.html").read_text()
    # in this process the package is not installed: its results load, but its tables are unknown, and the
    # message says why
    from reports import ReportError, tables_for

    result = RunResult.load(out)
    with pytest.raises(ReportError, match="results of suite 'final-frame', which is not registered here. "
                                          "Registered: controllability.*entry-point group harness.suites"):
        tables_for(result)


def test_a_suite_declares_its_name_and_report_tables():
    from harness.suites import Suite

    with pytest.raises(TypeError, match="must set the class attribute `name`"):
        type("NoName", (Suite,), {"report_tables": "m:f"})
    with pytest.raises(TypeError, match="`report_tables` must name a function as 'module:function'"):
        type("NoTables", (Suite,), {"name": "no-tables"})
    with pytest.raises(TypeError, match="`platform_tables` must name a function"):
        type("BadPlatforms", (Suite,), {"name": "bad", "report_tables": "m:f", "platform_tables": "m.f"})


def test_only_a_suite_with_tables_over_platforms_runs_over_them(tmp_path):
    from harness.errors import ConfigError
    from harness.runner import run_over_platforms

    with pytest.raises(ConfigError, match="suite shuffle: has no table over platforms .*compare platforms: "
                                          "fidelity"):
        run_over_platforms("shuffle", ["metaworld", "libero"], profile="smoke", out=tmp_path)


class MeanMotionAdapter(WorldModel):
    """A trainable toy: learns the mean per-pixel change over one chunk on the training split and adds it."""

    name = "mean-motion-test"
    trainable = True
    trained = 0

    def __init__(self, deltas: dict[str, np.ndarray]):
        self.deltas = deltas

    def capabilities(self):
        return Capabilities(views=tuple(self.deltas))

    @classmethod
    def train(cls, ctx: LoadContext, resume=True, show_progress=True):
        cls.trained += 1
        reader = DatasetReader(ctx.dataset_dir)
        chunk = ctx.profile.eval.chunk
        sums = {v: np.zeros((ctx.resolution, ctx.resolution, 3)) for v in ctx.views}
        n = 0
        for ref in reader.episodes(split="train"):
            for t in reader.window_starts(ref, chunk)[::chunk]:
                w = reader.window(ref, t, chunk)
                for v in ctx.views:
                    sums[v] += w.target[v].astype(np.float64) - w.current[v]
                n += 1
        save_file({v: (s / max(n, 1)).astype(np.float32) for v, s in sums.items()},
                  str(ctx.checkpoint_dir / "model.safetensors"))
        (ctx.checkpoint_dir / "config.json").write_text(json.dumps({"chunk": chunk, "windows": n}))
        return {"windows": n}

    @classmethod
    def load(cls, ctx: LoadContext):
        return cls(load_file(str(ctx.checkpoint_dir / "model.safetensors")))

    def start(self, batch):
        self.ids, self.last = batch.session_ids, {v: x.astype(np.float32) for v, x in batch.frames.items()}

    def step(self, actions):
        self.last = {v: np.clip(x + self.deltas[v], 0, 255) for v, x in self.last.items()}
        return Prediction(self.ids, {v: np.round(x).astype(np.uint8) for v, x in self.last.items()})


def test_run_trains_a_trainable_model_first_then_reuses_it(tmp_path, monkeypatch, suite_dataset, smoke_profile):
    monkeypatch.setenv("HARNESS_CACHE", str(tmp_path / "cache"))
    ADAPTERS.register(MeanMotionAdapter.name, MeanMotionAdapter)
    try:
        said = []
        # not named and not trained: the default model set skips it, saying how to include it
        run_suite("controllability", profile=smoke_profile, dataset=suite_dataset, out=tmp_path / "default",
                  show_progress=False, say=said.append)
        assert MeanMotionAdapter.trained == 0
        assert "harness train --model" in RunResult.load(tmp_path / "default").skipped_models[MeanMotionAdapter.name]
        kw = dict(models=[MeanMotionAdapter.name], profile=smoke_profile, dataset=suite_dataset,
                  show_progress=False, say=said.append)
        run_suite("controllability", out=tmp_path / "a", **kw)
        assert MeanMotionAdapter.trained == 1
        assert any("no finished checkpoint" in s and "training one first" in s for s in said)
        ckpts = list((tmp_path / "cache" / "checkpoints" / MeanMotionAdapter.name).iterdir())
        assert len(ckpts) == 1 and (ckpts[0] / COMPLETE).exists() and (ckpts[0] / "model.safetensors").exists()
        said.clear()
        run_suite("controllability", out=tmp_path / "b", **kw)
        assert MeanMotionAdapter.trained == 1 and not any("training" in s for s in said)
        assert RunResult.load(tmp_path / "b").models[MeanMotionAdapter.name].metrics["lpips_expert"].n > 0
        # `harness train` alone retrains into the same place
        from harness.cli import main

        assert main(["train", "--model", MeanMotionAdapter.name, "--profile", "smoke", "--dataset",
                     str(suite_dataset), "--quiet"]) == 0
        assert MeanMotionAdapter.trained == 2
        # once trained, the default model set includes it
        run_suite("controllability", profile=smoke_profile, dataset=suite_dataset, out=tmp_path / "default2",
                  show_progress=False, say=said.append)
        assert MeanMotionAdapter.name in RunResult.load(tmp_path / "default2").models
        assert main(["train", "--model", "copy-last", "--profile", "smoke", "--dataset", str(suite_dataset)]) == 2
    finally:
        ADAPTERS.unregister(MeanMotionAdapter.name)


class _WithMemory(WorldModel):
    """copy-last that claims a keyframe memory and offers the no-memory variant (Table 2's ablation rows)."""

    name = "with-memory-test"

    def capabilities(self):
        return Capabilities(memory=True, no_memory_variant=True)

    def without_memory(self):
        m = _WithMemory()
        m.variant = "no-memory"
        return m

    def start(self, batch):
        self.b = batch

    def step(self, actions):
        return Prediction(self.b.session_ids, dict(self.b.frames))


def test_consistency_runs_the_no_memory_variant(tmp_path, suite_dataset, smoke_profile):
    ADAPTERS.register(_WithMemory.name, _WithMemory)
    try:
        run_suite("consistency", models=[_WithMemory.name], profile=smoke_profile, dataset=suite_dataset,
                  out=tmp_path, show_progress=False, say=lambda m: None)
    finally:
        ADAPTERS.unregister(_WithMemory.name)
    build_report(tmp_path)
    res = RunResult.load(tmp_path)
    assert set(res.models) == {"with-memory-test", "with-memory-test[no-memory]"}
    ablation = res.models["with-memory-test[no-memory]"]
    assert ablation.variant == "no-memory" and ablation.display_name == "with-memory-test (w/o memory)"
    assert ablation.metrics["round_trip_h2"].n > 0
    assert "(w/o memory)" in (tmp_path / "report" / "consistency_round_trip.md").read_text()

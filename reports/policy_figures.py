"""Report figures of the policy-evaluation suites (PNG, matplotlib on the Agg backend, as reports/figures.py).

- ``ranking_scatter`` (policy-eval, paper Fig. 6): one panel per model, real (x) vs imagined (y) success per
  policy with their 95% intervals, the diagonal y = x, Pearson r and MMRV in the panel title.
- ``real_vs_auto`` (progress, Fig. 5b): Real vs Auto success per policy checkpoint, grouped bars, one panel per
  model that decides success by its progress token.
- ``progress_curves`` (progress, Fig. 5a): the progress such a model predicts after each chunk, for one rollout
  that really succeeded and one that really failed (the simulator's progress of the same episode dashed where
  the records carry it, ``real_progress``).

Each is ``(result, out_dir) -> Path | None`` as ``reports.build.build_report`` calls a suite's ``report_figures``;
``None`` when the run has nothing to plot. ``progress_curves`` reads the per-episode records (``episodes.jsonl``)
of the run directory: ``build_report`` passes ``run_dir`` to a figure that takes it. Called without it, it looks
in the folder above ``out_dir`` (``<run_dir>/report/``) or ``out_dir`` itself, whichever holds this run's
results.json (same suite and creation time) beside an episodes.jsonl, and warns and draws nothing otherwise.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: no display on a benchmark machine

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.results import MetricValue, ModelResult, ResultsError, RunResult  # noqa: E402
from reports.errors import ReportError  # noqa: E402
from reports.figures import provenance_line  # noqa: E402
from reports.policy_tables import (RANKING, imagined_rate, judge_name, model_label, policy_ids,  # noqa: E402
                                   progress_token_keys, real_rates)
from reports.tables import find_metric, ordered_keys  # noqa: E402

RANKING_FIGURE = "policy_ranking.png"
REAL_VS_AUTO_FIGURE = "progress_real_vs_auto.png"
PROGRESS_CURVES_FIGURE = "progress_curves.png"
EPISODES = "episodes.jsonl"


# ---------------------------------------------------------------- shared

def _err(m: MetricValue) -> list[list[float]]:
    """[[lower], [upper]] error-bar lengths of an entry's interval (0 where it has none)."""
    lo = 0.0 if math.isnan(m.ci_low) else max(0.0, m.value - m.ci_low)
    hi = 0.0 if math.isnan(m.ci_high) else max(0.0, m.ci_high - m.value)
    return [[lo], [hi]]


def _interval_text(m: MetricValue | None, name: str, undefined: str) -> str:
    if m is None:
        return f"{name} not measured"
    if math.isnan(m.value):
        return f"{name} {undefined}"
    ci = "" if math.isnan(m.ci_low) or math.isnan(m.ci_high) else f" [{m.ci_low:.3f}, {m.ci_high:.3f}]"
    return f"{name} = {m.value:.3f}{ci}"


def ranking_text(model: ModelResult) -> str:
    """``r = 0.912 [0.700, 0.990], MMRV = 0.013 [...]`` (``r undefined (constant)`` for a NaN r)."""
    return (_interval_text(find_metric(model, "pearson_r", RANKING), "r", "undefined (constant)") + ", "
            + _interval_text(find_metric(model, "mmrv", RANKING), "MMRV", "undefined"))


def judges_line(result: RunResult, keys: list[str]) -> str:
    return "imagined success judged by: " + "; ".join(f"{result.models[k].display_name}: {judge_name(result.models[k])}"
                                                      for k in keys)


def _footer(fig, result: RunResult, keys: list[str]) -> None:
    fig.text(0.01, 0.035, provenance_line(result), fontsize=7, color="gray")
    fig.text(0.01, 0.01, judges_line(result, keys), fontsize=7, color="gray")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)
    return path


def _policy_colors(policies: list[str]) -> dict[str, tuple]:
    cmap = plt.get_cmap("tab10" if len(policies) <= 10 else "tab20")
    return {p: cmap(i % cmap.N) for i, p in enumerate(policies)}


# ---------------------------------------------------------------- Fig. 6

def ranking_scatter(result: RunResult, out_dir: str | Path) -> Path | None:
    """Paper Fig. 6: per model, every policy's real (x) vs imagined (y) success rate, the diagonal, r and MMRV."""
    policies, real = policy_ids(result), real_rates(result)
    panels = []
    for key in ordered_keys(result):
        points = [(p, real[p], im) for p in policies if p in real and (im := imagined_rate(result.models[key], p))]
        points = [(p, r, im) for p, r, im in points if not (math.isnan(r.value) or math.isnan(im.value))]
        if points:
            panels.append((key, points))
    if not panels:
        return None
    colors = _policy_colors(policies)
    cols = min(len(panels), 3)
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols, 4.3 * rows + 0.9), dpi=100, squeeze=False)
    handles = {}
    for ax, (key, points) in zip(axes.flat, panels):
        model = result.models[key]
        ax.plot([0, 1], [0, 1], linestyle="--", color="gray", linewidth=1, label="y = x")
        for p, r, im in points:
            h = ax.errorbar(r.value, im.value, xerr=_err(r), yerr=_err(im), fmt="o", color=colors[p], capsize=2,
                            markersize=6, label=p)
            handles.setdefault(p, h)
        ax.set_xlim(-0.05, 1.05)
        ax.set_ylim(-0.05, 1.05)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("real success rate (simulator)")
        ax.set_ylabel("imagined success rate")
        ax.set_title(f"{model_label(model)}\njudge: {judge_name(model)}\n{ranking_text(model)}", fontsize=8)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    fig.legend([handles[p] for p in policies if p in handles], [p for p in policies if p in handles],
               loc="upper right", fontsize=7, title="policy", title_fontsize=7)
    fig.suptitle("Real vs imagined success per policy (cf. paper Fig. 6); error bars: 95% interval over episodes",
                 fontsize=10)
    _footer(fig, result, [k for k, _ in panels])
    fig.tight_layout(rect=(0, 0.06, 0.86, 0.95))
    return _save(fig, Path(out_dir) / RANKING_FIGURE)


# ---------------------------------------------------------------- Fig. 5b

def real_vs_auto(result: RunResult, out_dir: str | Path) -> Path | None:
    """Paper Fig. 5b: Real vs Auto success per policy checkpoint, one panel per progress-token model."""
    policies, real = policy_ids(result), real_rates(result)
    panels = []
    for key in progress_token_keys(result):
        bars = [(p, real[p], im) for p in policies if p in real and (im := imagined_rate(result.models[key], p))]
        if bars:
            panels.append((key, bars))
    if not panels:
        return None
    width = max(8.0, 1.1 * max(len(b) for _, b in panels) + 3)
    fig, axes = plt.subplots(len(panels), 1, figsize=(width, 3.6 * len(panels) + 1.0), dpi=100, squeeze=False)
    for ax, (key, bars) in zip(axes[:, 0], panels):
        model = result.models[key]
        x = np.arange(len(bars))
        series = (("Real", 1, "tab:gray"), ("Auto (imag.)", 2, "tab:blue"))
        for offset, (name, which, color) in zip((-0.2, 0.2), series):
            values = [np.nan_to_num(b[which].value) for b in bars]
            err = np.array([_err(b[which]) for b in bars])[:, :, 0].T
            ax.bar(x + offset, values, 0.4, yerr=err, capsize=3, color=color, label=name)
        ax.set_xticks(x, [b[0] for b in bars], rotation=20, fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        ax.set_title(f"{model_label(model)} (judge: {judge_name(model)})\n{ranking_text(model)}", fontsize=8)
    fig.suptitle("Real vs Auto success per policy checkpoint (cf. paper Fig. 5b); error bars: 95% interval",
                 fontsize=10)
    _footer(fig, result, [k for k, _ in panels])
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    return _save(fig, Path(out_dir) / REAL_VS_AUTO_FIGURE)


# ---------------------------------------------------------------- Fig. 5a

def _same_run(result: RunResult, folder: Path) -> bool:
    if not ((folder / "results.json").is_file() and (folder / EPISODES).is_file()):
        return False
    try:
        other = RunResult.load(folder)
    except ResultsError:
        return False
    return other.suite == result.suite and other.created == result.created


def find_run_dir(result: RunResult, out_dir: str | Path, run_dir: str | Path | None = None) -> Path | None:
    """The run directory holding ``result``'s episodes.jsonl: ``run_dir`` when given, else ``out_dir``'s parent
    (``build_report``'s default ``<run_dir>/report/``) or ``out_dir``, checked against results.json."""
    if run_dir is not None:
        return Path(run_dir)
    out = Path(out_dir).resolve()
    return next((d for d in (out.parent, out) if _same_run(result, d)), None)


def read_records(run_dir: Path) -> list[dict]:
    """episodes.jsonl, a torn last line (a killed run) left out; one record per (model, policy, episode), the last
    one kept where a resumed run wrote one twice."""
    path = run_dir / EPISODES
    if not path.is_file():
        raise ReportError(f"{path}: no episodes.jsonl; the progress curves need the run's per-episode records")
    lines = path.read_text().splitlines()
    out: dict[tuple, dict] = {}
    for i, line in enumerate(lines):
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                continue
            raise ReportError(f"{path}: line {i + 1} is not valid JSON (only a torn last line is skipped)") from None
        out[(r.get("model"), r.get("policy"), r.get("episode"))] = r
    return list(out.values())


def pick_curves(result: RunResult, records: list[dict]) -> list[dict]:
    """One record that really succeeded and one that really failed, deterministically: policies from the highest
    real success rate down (ties in policy order), within a policy the first episode by key; the success and the
    failure each from the first policy that has one (so both come from the best policy where it has both)."""
    real = real_rates(result)
    def rate(p: str) -> float:
        v = real[p].value if p in real else math.nan
        return -1.0 if math.isnan(v) else v

    order = sorted(policy_ids(result), key=lambda p: -rate(p))  # stable: ties keep the policy order
    by_policy = {p: sorted((r for r in records if r.get("policy") == p and r.get("progress")),
                           key=lambda r: str(r.get("episode"))) for p in order}
    picked = []
    for want in (True, False):
        hit = next((r for p in order for r in by_policy[p] if bool(r.get("success")) == want), None)
        if hit is not None:
            picked.append(hit)
    return picked


def progress_curves(result: RunResult, out_dir: str | Path, run_dir: str | Path | None = None) -> Path | None:
    """Paper Fig. 5a: for each progress-token model, its predicted progress after every chunk of a rollout that
    really succeeded and one that really failed (the simulator's progress dashed where recorded)."""
    keys = progress_token_keys(result)
    if not keys:
        return None
    found = find_run_dir(result, out_dir, run_dir)
    if found is None:
        warnings.warn(f"progress_curves: no run directory with this run's results.json and {EPISODES} at or above "
                      f"{out_dir}; the Fig. 5a curves are not drawn (pass run_dir, or write the report to "
                      "<run_dir>/report)", stacklevel=2)
        return None
    records = read_records(found)
    panels = []
    for key in keys:
        picked = pick_curves(result, [r for r in records if r.get("model") == key])
        if picked:
            panels.append((key, picked))
    if not panels:
        return None
    chunk = result.config.get("chunk")
    fig, axes = plt.subplots(1, len(panels), figsize=(max(7.5, 6.0 * len(panels)), 4.8), dpi=100, squeeze=False)
    for ax, (key, picked) in zip(axes[0], panels):
        model = result.models[key]
        for rec, color in zip(picked, ("tab:green", "tab:red")):
            pred = [float(v) for v in rec["progress"]]
            x = np.arange(1, len(pred) + 1) * (chunk or 1)
            real_word = "success" if rec.get("success") else "failure"
            imag_word = "success" if rec.get("imagined_success") else "failure"
            ax.plot(x, pred, marker="o", color=color, label=f"{rec.get('policy')} {rec.get('episode')}: predicted "
                                                            f"(imagined {imag_word}); real {real_word}")
            if rec.get("real_progress"):
                rp = [float(v) for v in rec["real_progress"]]
                ax.plot(np.arange(1, len(rp) + 1) * (chunk or 1), rp, linestyle="--", color=color,
                        label="simulator's progress, same policy and episode")
        ax.axhline(1.0, color="gray", linewidth=0.8, linestyle=":")
        ax.set_ylim(-0.05, 1.1)
        ax.set_xlabel("environment step" if chunk else "chunk")
        ax.set_ylabel("progress")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
        missing = "" if any(r.get("real_progress") for r in picked) else "; no simulator progress recorded"
        ax.set_title(f"{model_label(model)} (judge: {judge_name(model)}){missing}", fontsize=8)
    # two lines: one panel is narrower than the sentence
    fig.suptitle("Predicted progress of a success and a failure rollout (cf. paper Fig. 5a)\nsuccess: progress 1.0 "
                 "after the final chunk", fontsize=10)
    _footer(fig, result, [k for k, _ in panels])
    fig.tight_layout(rect=(0, 0.06, 1, 0.94))
    return _save(fig, Path(out_dir) / PROGRESS_CURVES_FIGURE)

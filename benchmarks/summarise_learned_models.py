"""The learned models side by side, from suite runs: Table 1, Table 5, the shuffle table and the sensitivity table,
every number with its bootstrap 95% interval, plus the paper's orderings checked on the measurements.

    .venv/bin/python benchmarks/summarise_learned_models.py --controllability RUN --consistency RUN \\
        --shuffle RUN --sensitivity RUN [--out benchmarks/results/learned_models_quick.md]

Differences (Failure − Expert ΔLPIPS, shuffled − aligned, w/o memory − with memory) are bootstrapped over
episodes: independent resamples of the two subsets for the rise, paired resamples (same episodes) otherwise.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from harness.results import RunResult, read_episodes

LEARNED = ("dworldeval", "worldgym", "ctrlworld", "worldeval")
REFERENCE = ("oracle", "copy-last", "tokenized-oracle", "tokenized-oracle[residual]", "tokenized-oracle[change]",
             "vae-oracle", "vae-oracle[residual]")
RESAMPLES, SEED = 1000, 0


def cell(m) -> str:
    if m is None or m.n == 0 or not np.isfinite(m.value):
        return "—"
    return f"{m.value:.3f} [{m.ci_low:.3f}, {m.ci_high:.3f}]"


def interval(values: np.ndarray) -> str:
    values = values[np.isfinite(values)]
    if not len(values):
        return "—"
    rng = np.random.default_rng(SEED)
    means = [values[rng.integers(0, len(values), len(values))].mean() for _ in range(RESAMPLES)]
    return f"{values.mean():+.3f} [{np.percentile(means, 2.5):+.3f}, {np.percentile(means, 97.5):+.3f}]"


def rise(a: np.ndarray, b: np.ndarray) -> tuple[float, str]:
    """mean(b) − mean(a) with independent resamples of the two."""
    rng = np.random.default_rng(SEED)
    d = [b[rng.integers(0, len(b), len(b))].mean() - a[rng.integers(0, len(a), len(a))].mean()
         for _ in range(RESAMPLES)]
    v = b.mean() - a.mean()
    return v, f"{v:+.3f} [{np.percentile(d, 2.5):+.3f}, {np.percentile(d, 97.5):+.3f}]"


def rows(result: RunResult) -> list[str]:
    keys = [k for k in list(REFERENCE) + [k for k in result.models if k not in REFERENCE] if k in result.models]
    return keys


def provenance(result: RunResult, path: str) -> str:
    return (f"`{path}`: suite {result.suite}, profile {result.profile}, dataset {result.dataset['recipe_hash']}, "
            f"metric {result.metric_backbone}, git {result.git_hash[:7]}, {result.created}")


def controllability(run: str, out: list[str], findings: list[str]) -> None:
    r = RunResult.load(run)
    eps = read_episodes(run)
    v = r.dataset["third_person_view"]
    out += ["## Table 1: controllability (open loop on ground-truth chunks)", "", provenance(r, run), "",
            "| model | LPIPS Expert | ΔLPIPS Expert | ΔLPIPS Failure | rise Failure − Expert | success = real, Expert | "
            "success = real, Failure | judge |", "|---|---|---|---|---|---|---|---|"]
    rises = {}
    for k in rows(r):
        m = r.models[k].metrics
        e = eps[(eps.model == k)]
        a = e[e.subset == "expert"][f"values.{v}.delta_lpips"].to_numpy(float)
        b = e[e.subset == "failure"][f"values.{v}.delta_lpips"].to_numpy(float)
        val, text = rise(a[np.isfinite(a)], b[np.isfinite(b)]) if len(a) and len(b) else (np.nan, "—")
        rises[k] = val
        out.append(f"| {r.models[k].display_name} | {cell(m.get('lpips_expert'))} | {cell(m.get('delta_lpips_expert'))} "
                   f"| {cell(m.get('delta_lpips_failure'))} | {text} | {cell(m.get('success_accuracy_expert'))} | "
                   f"{cell(m.get('success_accuracy_failure'))} | {r.models[k].progress_judge or '—'} |")
    out.append("")
    learned = [k for k in LEARNED if k in r.models]
    if learned:
        fail = {k: r.models[k].metrics["delta_lpips_failure"].value for k in learned}
        best = min(fail, key=fail.get)
        findings.append(f"Lowest Failure ΔLPIPS among the learned models: **{best}** ({fail[best]:.3f}); "
                        + ", ".join(f"{k} {fail[k]:.3f}" for k in learned) + ". The paper: dWorldEval lowest.")
        small = min(learned, key=lambda k: rises[k])
        findings.append(f"Smallest Expert → Failure rise: **{small}** ({rises[small]:+.3f}); "
                        + ", ".join(f"{k} {rises[k]:+.3f}" for k in learned) + ". The paper: dWorldEval smallest.")


def consistency(run: str, out: list[str], findings: list[str]) -> None:
    r = RunResult.load(run)
    eps = read_episodes(run)
    hs = sorted({int(k.split("_h")[1]) for m in r.models.values() for k in m.metrics if k.startswith("round_trip_h")})
    out += ["## Table 5: round-trip consistency against H (forward H chunks, then their inverses)", "",
            provenance(r, run), "", "| model | " + " | ".join(f"H = {h}" for h in hs) + " |",
            "|---|" + "---|" * len(hs)]
    for k in rows(r):
        m = r.models[k].metrics
        out.append(f"| {r.models[k].display_name} | " + " | ".join(cell(m.get(f"round_trip_h{h}")) for h in hs) + " |")
    out += ["", "Memory ablation: round-trip error (mean over the scored views, as above) without memory minus with "
            "memory, paired by episode (above 0: memory lowers the drift).", "", "| model | " + " | ".join(f"H = {h}" for h in hs) + " |",
            "|---|" + "---|" * len(hs)]
    for k in LEARNED:
        ablation = f"{k}[no-memory]"
        if k not in r.models or ablation not in r.models:
            continue
        cells, signs = [], []
        # Table 5's round trip is the mean over every view the suite scores, per rollout
        cols = [c for c in eps.columns if c.startswith("values.") and c.endswith(".round_trip")]
        for h in hs:
            a = eps[(eps.model == k) & (eps.H == h)].set_index("episode_id")[cols].mean(axis=1)
            b = eps[(eps.model == ablation) & (eps.H == h)].set_index("episode_id")[cols].mean(axis=1)
            d = (b - a.reindex(b.index)).to_numpy(float)
            cells.append(interval(d))
            signs.append(np.nanmean(d))
        out.append(f"| {k} | " + " | ".join(cells) + " |")
        findings.append(f"Memory and round-trip drift, {k}: w/o − with memory "
                        + ", ".join(f"H={h} {s:+.3f}" for h, s in zip(hs, signs))
                        + " (the paper: memory lowers the drift, more at larger H).")
    out.append("")


def shuffle(run: str, out: list[str], findings: list[str]) -> None:
    r = RunResult.load(run)
    eps = read_episodes(run)
    v = r.dataset["third_person_view"]
    out += ["## Table 6: action shuffle (every condition scored against the episode's real future)", "",
            provenance(r, run), "", "| model | ΔLPIPS aligned | ΔLPIPS shuffled | shuffled − aligned (paired) | "
            "LPIPS aligned | LPIPS shuffled |", "|---|---|---|---|---|---|"]
    for k in rows(r):
        m = r.models[k].metrics
        e = eps[eps.model == k]
        a = e[e.condition == "aligned"].set_index("episode_id")[f"values.{v}.delta_lpips"]
        b = e[e.condition == "shuffled"].set_index("episode_id")[f"values.{v}.delta_lpips"]
        d = (b - a.reindex(b.index)).to_numpy(float)
        out.append(f"| {r.models[k].display_name} | {cell(m.get('delta_lpips_aligned'))} | "
                   f"{cell(m.get('delta_lpips_shuffled'))} | {interval(d)} | {cell(m.get('lpips_aligned'))} | "
                   f"{cell(m.get('lpips_shuffled'))} |")
        if k in LEARNED:
            findings.append(f"Shuffled − aligned ΔLPIPS, {k}: {interval(d)} (above 0: the model follows its actions).")
    out.append("")


def sensitivity(run: str, out: list[str], findings: list[str]) -> None:
    r = RunResult.load(run)
    out += ["## Sensitivity (not in the paper): one chunk from real frames under own / other / no-op actions", "",
            provenance(r, run), "", "| model | LPIPS own | gap other − own (LPIPS) | response to other actions | "
            "response to no-op | effect ΔLPIPS own |", "|---|---|---|---|---|---|"]
    for k in rows(r):
        m = r.models[k].metrics
        out.append(f"| {r.models[k].display_name} | {cell(m.get('lpips_own'))} | {cell(m.get('gap_lpips_other'))} | "
                   f"{cell(m.get('response_other'))} | {cell(m.get('response_noop'))} | "
                   f"{cell(m.get('effect_delta_lpips_own'))} |")
        if k in LEARNED and "gap_lpips_other" in m:
            g = m["gap_lpips_other"]
            findings.append(f"Sensitivity gap (LPIPS under another window's actions minus own), {k}: {g.value:+.4f} "
                            f"[{g.ci_low:+.4f}, {g.ci_high:+.4f}]; response {m['response_other'].value:.4f}.")
    out.append("")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--controllability")
    p.add_argument("--consistency")
    p.add_argument("--shuffle")
    p.add_argument("--sensitivity")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "learned_models_quick.md"))
    args = p.parse_args()
    out = ["# The learned world models side by side (generated by benchmarks/summarise_learned_models.py)", "",
           "Cells: mean [bootstrap 95% interval]. Reference rows (oracle, copy-last and the ceilings "
           "tokenized-oracle and vae-oracle with their variants) are not world models under test. Every figure names its run: platform Meta-World, profile, metric backbone, judge.", ""]
    findings: list[str] = []
    for name, fn in (("controllability", controllability), ("consistency", consistency), ("shuffle", shuffle),
                     ("sensitivity", sensitivity)):
        if getattr(args, name):
            fn(getattr(args, name), out, findings)
    out += ["## The paper's orderings, checked", ""] + [f"- {f}" for f in findings] + [""]
    Path(args.out).write_text("\n".join(out))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

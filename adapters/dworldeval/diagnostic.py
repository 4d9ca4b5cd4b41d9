"""The action diagnostic of training: is the transformer learning what its actions do?

On a fixed set of validation windows (chosen once, with a fixed seed, from the validation episodes; the same
windows at every call, in every variant and after a resume) at the suites' chunk length Δ, with the history
present as at inference, the whole target masked and the model in eval mode, it scores one forward per
condition of the action segment:

- ``own``: the window's own action tokens;
- ``shuffled``: the action tokens of the next window of the fixed list (rolled by one, so no window keeps its
  own);
- ``zeroed``: the FAST encoding of an all-zero action chunk of length Δ (no motion, in action units);
- ``own_guided``: the own actions under classifier-free guidance, when ``guidance_scale`` != 1.

Per condition: cross-entropy and argmax accuracy over the visual target cells, split into the cells whose
code changes (target code != current code at the same view and cell; for change tokens, target != NULL) and
those that do not; the progress token's cross-entropy and accuracy; the share of cells that change in the truth
and the share the argmax predicts to change. The gaps ``gap_shuffled_ce_changed`` and ``gap_zeroed_ce_changed``
(that condition's ``ce_changed`` minus own's) are above 0 only when the model uses its actions where things
move; "predict no change" scores well on the unchanged cells whatever the actions say.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from adapters.dworldeval.diffusion import guided_logits
from adapters.dworldeval.sequence import MASK, PAD, no_change_targets

CONDITIONS = ("own", "shuffled", "zeroed")
WINDOW_SEED = 20240613  # one constant, not cfg.seed: variants and seeds are all scored on the same windows
BATCH = 32  # windows per forward


@dataclass(frozen=True)
class Window:
    """One training or validation window: frames ``t`` (current) and ``t + chunk`` (target) of an episode."""

    episode_id: str
    chunk: int  # Δ
    t: int
    history: bool = True  # False: the memory is dropped as a whole (history dropout)


def fixed_windows(refs, chunk: int, n: int, seed: int = WINDOW_SEED) -> list[Window]:
    """``n`` windows at Δ = ``chunk`` from the episodes ``refs`` long enough for it, drawn with ``seed``
    (the same list on every call with the same episodes); empty when no episode is long enough."""
    eligible = sorted((r for r in refs if r.length >= chunk), key=lambda r: r.episode_id)
    if not eligible:
        return []
    rng = np.random.default_rng(seed)
    out = []
    for i in rng.integers(len(eligible), size=n):
        ref = eligible[int(i)]
        out.append(Window(ref.episode_id, chunk, int(rng.integers(0, ref.length - chunk + 1))))
    return out


def condition_inputs(own: torch.Tensor, layout, vocab, zero_actions: list[int]) -> tuple[dict, torch.Tensor]:
    """The diagnostic's inputs from the clean sequences ``own`` int64 (N, n): ({condition: tokens int64 (N, n)
    with the whole target [MASK]}, the true target int64 (N, t)). ``zero_actions``: FAST ids of the all-zero
    chunk (the ``zeroed`` condition's action segment for every window)."""
    if own.shape[0] < 2:
        raise ValueError(f"own: expected at least 2 windows (the shuffled condition gives each one another's "
                         f"actions), got {own.shape[0]}")
    if len(zero_actions) > layout.action_len:
        raise ValueError(f"zero_actions: {len(zero_actions)} FAST tokens, the layout holds {layout.action_len}")
    acts = slice(layout.action_start, layout.target_start)
    truth = own[:, layout.target_start:].clone()
    shuffled = own.clone()
    shuffled[:, acts] = own.roll(1, dims=0)[:, acts]
    zeroed = own.clone()
    zeroed[:, acts] = PAD
    zeroed[:, layout.action_start: layout.action_start + len(zero_actions)] = \
        torch.as_tensor(zero_actions, dtype=torch.long) + vocab.action0
    inputs = {"own": own.clone(), "shuffled": shuffled, "zeroed": zeroed}
    for x in inputs.values():
        x[:, layout.target_start:] = MASK
    return inputs, truth


def _mean(total: float, count: float) -> float | None:
    return float(total / count) if count else None  # None, not NaN: the curve is JSON


@torch.no_grad()
def score_condition(net, inputs: torch.Tensor, truth: torch.Tensor, guidance_scale: float = 1.0,
                    batch: int = BATCH) -> dict:
    """Teacher-forced scores of one condition: ``inputs`` int64 (N, n) (target [MASK]), ``truth`` int64 (N, t)."""
    layout, vocab = net.layout, net.vocab
    device = next(net.parameters()).device
    keys = ("ce_changed", "ok_changed", "n_changed", "ce_unchanged", "ok_unchanged", "n_unchanged",
            "pred_changed", "progress_ce", "progress_ok", "n")
    s = dict.fromkeys(keys, 0.0)
    for i in range(0, inputs.shape[0], batch):
        x, y = inputs[i: i + batch].to(device), truth[i: i + batch].to(device)
        vis, prog = guided_logits(net, x, guidance_scale)
        vis_y, prog_y = y[:, :-1] - vocab.target0, y[:, -1] - vocab.progress0
        current = no_change_targets(x, layout, vocab)  # the current code, or NULL for change tokens
        ce = F.cross_entropy(vis.float().transpose(1, 2), vis_y, reduction="none")  # (b, t-1)
        pred = vis.argmax(-1)
        ok, changed = pred == vis_y, vis_y != current
        s["ce_changed"] += float(ce[changed].sum())
        s["ok_changed"] += float(ok[changed].sum())
        s["n_changed"] += float(changed.sum())
        s["ce_unchanged"] += float(ce[~changed].sum())
        s["ok_unchanged"] += float(ok[~changed].sum())
        s["n_unchanged"] += float((~changed).sum())
        s["pred_changed"] += float((pred != current).sum())
        s["progress_ce"] += float(F.cross_entropy(prog.float(), prog_y, reduction="sum"))
        s["progress_ok"] += float((prog.argmax(-1) == prog_y).sum())
        s["n"] += x.shape[0]
    cells = s["n_changed"] + s["n_unchanged"]
    return {"ce_changed": _mean(s["ce_changed"], s["n_changed"]), "acc_changed": _mean(s["ok_changed"], s["n_changed"]),
            "ce_unchanged": _mean(s["ce_unchanged"], s["n_unchanged"]),
            "acc_unchanged": _mean(s["ok_unchanged"], s["n_unchanged"]),
            "ce": _mean(s["ce_changed"] + s["ce_unchanged"], cells),
            "acc": _mean(s["ok_changed"] + s["ok_unchanged"], cells),
            "progress_ce": _mean(s["progress_ce"], s["n"]), "progress_acc": _mean(s["progress_ok"], s["n"]),
            "changed_share": _mean(s["n_changed"], cells), "predicted_change_share": _mean(s["pred_changed"], cells)}


def _gap(a: dict, b: dict) -> float | None:
    return None if a["ce_changed"] is None or b["ce_changed"] is None else a["ce_changed"] - b["ce_changed"]


def teacher_forced_diagnostic(net, inputs: dict, truth: torch.Tensor, guidance_scale: float = 1.0,
                              batch: int = BATCH) -> dict:
    """Every condition of ``inputs`` (``condition_inputs``) scored in eval mode, without gradients, ``batch``
    windows a forward, plus ``own_guided`` when ``guidance_scale`` != 1 and the two gaps (module docstring).
    The module's train/eval mode is restored."""
    was_training = net.training
    net.eval()
    try:
        out = {name: score_condition(net, x, truth, 1.0, batch) for name, x in inputs.items()}
        if guidance_scale != 1.0:
            out["own_guided"] = score_condition(net, inputs["own"], truth, guidance_scale, batch)
    finally:
        net.train(was_training)
    out["gap_shuffled_ce_changed"] = _gap(out["shuffled"], out["own"])
    out["gap_zeroed_ce_changed"] = _gap(out["zeroed"], out["own"])
    return out


class ActionDiagnostic:
    """The diagnostic of one training: its windows and inputs are built once (``fixed_windows``), each call
    scores the model as it is now. ``build_tokens(windows)`` gives the clean sequences of a window list."""

    def __init__(self, model, windows: list[Window], build_tokens, guidance_scale: float = 1.0) -> None:
        self.net, self.windows, self.guidance_scale = model.net, windows, guidance_scale
        self.chunk = windows[0].chunk
        zero = model.action_tokens([np.zeros((self.chunk, model.actions.action_dim), dtype=np.float32)])[0]
        self.inputs, self.truth = condition_inputs(build_tokens(windows), model.layout, model.vocab, zero)

    def __call__(self, step: int, seconds: float) -> dict:
        """One point of the curve: ``{"step", "seconds" (training seconds so far), condition dicts, gaps}``."""
        return {"step": int(step), "seconds": round(float(seconds), 1),
                **teacher_forced_diagnostic(self.net, self.inputs, self.truth, self.guidance_scale)}

    def summary_line(self, point: dict) -> str:
        """A one-line account of a curve point for the training log."""
        def f(v, fmt=".3f"):
            return "n/a" if v is None else format(v, fmt)

        own, sh, ze = point["own"], point["shuffled"], point["zeroed"]
        line = (f"dworldeval: diagnostic at step {point['step']} (Δ = {self.chunk}, {len(self.windows)} windows): "
                f"CE on changed cells own {f(own['ce_changed'])}, shuffled {f(sh['ce_changed'])} "
                f"(gap {f(point['gap_shuffled_ce_changed'], '+.3f')}), zeroed {f(ze['ce_changed'])} "
                f"(gap {f(point['gap_zeroed_ce_changed'], '+.3f')}); acc changed/unchanged "
                f"{f(own['acc_changed'], '.2f')}/{f(own['acc_unchanged'], '.2f')}; predicted change "
                f"{f(own['predicted_change_share'], '.1%')} of cells vs {f(own['changed_share'], '.1%')} true; "
                f"progress acc {f(own['progress_acc'], '.2f')}")
        if "own_guided" in point:
            line += f"; guided CE changed {f(point['own_guided']['ce_changed'])}"
        return line

"""A success judge measured on imagined frames, calibrated for them, and the prevalence it implies.

Pure functions over per-rollout verdicts (docs/metrics.md#a-judge-on-imagined-frames):

- :func:`confusion_rates`: accuracy, precision, recall (sensitivity) and specificity of binary verdicts against
  the truth, with the prevalence and the rate of positive verdicts;
- :func:`fit_platt` / :func:`apply_platt`: logistic (Platt) recalibration of a judge's probabilities,
  ``p' = sigmoid(a · logit(p) + b)``, fitted by maximum likelihood on labelled rollouts, so the prior is the data's
  own (not the judge's balanced 50/50);
- :func:`rogan_gladen`: the prevalence corrected for a judge's known sensitivity and specificity,
  ``(q + Sp − 1) / (Se + Sp − 1)`` for an observed positive rate ``q``.
"""

from __future__ import annotations

import math

import numpy as np

_EPS = 1e-6


def _binary(name: str, a) -> np.ndarray:
    v = np.asarray(a)
    if v.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of booleans, got shape {v.shape}")
    return v.astype(bool)


#: the four rates of a judge's verdicts, in the order tables show them
RATES = ("accuracy", "precision", "recall", "specificity")


def confusion_masks(real, said) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{rate: (hit, among)}``: each rate of :data:`RATES` is the mean of ``hit`` over the items in ``among``
    (accuracy over all, precision over the positive verdicts, recall over the real successes, specificity over
    the real failures), so that a caller can put an interval on it by resampling those items."""
    r, s = _binary("real", real), _binary("said", said)
    if r.shape != s.shape:
        raise ValueError(f"real and said: expected equal lengths, got {r.size} and {s.size}")
    return {"accuracy": (r == s, np.ones_like(r)), "precision": (r, s), "recall": (s, r), "specificity": (~s, ~r)}


def confusion_rates(real, said) -> dict[str, float]:
    """Verdicts ``said`` against the truth ``real`` (1-D booleans of one length): the :data:`RATES`, the prevalence
    and the positive rate. Each is NaN where its denominator is empty (precision with no positive verdict, ...)."""
    masks = confusion_masks(real, said)
    out = {name: float(hit[among].mean()) if among.any() else math.nan for name, (hit, among) in masks.items()}
    r, s = masks["precision"][0], masks["recall"][0]
    return {**out, "prevalence": float(r.mean()) if r.size else math.nan,
            "positive_rate": float(s.mean()) if s.size else math.nan, "n": int(r.size)}


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), _EPS, 1 - _EPS)
    return np.log(p) - np.log1p(-p)


def fit_platt(probabilities, labels, ridge: float = 1e-3, iterations: int = 100) -> tuple[float, float]:
    """``(a, b)`` of ``p' = sigmoid(a · logit(p) + b)`` maximising the likelihood of ``labels`` (Newton's method;
    a small ridge on ``a`` and ``b`` keeps it finite when the labels are separable). With labels of one class
    only there is nothing to fit: ``ValueError``."""
    x = _logit(probabilities)
    y = _binary("labels", labels).astype(np.float64)
    if x.shape != y.shape:
        raise ValueError(f"probabilities and labels: expected equal lengths, got {x.size} and {y.size}")
    if y.size == 0 or y.min() == y.max():
        raise ValueError(f"fit_platt: needs labels of both classes, got {int(y.sum())} of {y.size} positive")
    X = np.stack([x, np.ones_like(x)], axis=1)
    w = np.array([1.0, 0.0])
    for _ in range(iterations):
        z = np.clip(X @ w, -30, 30)
        p = 1.0 / (1.0 + np.exp(-z))
        grad = X.T @ (p - y) + ridge * w
        hess = X.T @ (X * (p * (1 - p))[:, None]) + ridge * np.eye(2)
        step = np.linalg.solve(hess, grad)
        w = w - step
        if np.abs(step).max() < 1e-10:
            break
    return float(w[0]), float(w[1])


def apply_platt(probabilities, a: float, b: float) -> np.ndarray:
    """The recalibrated probabilities ``sigmoid(a · logit(p) + b)``."""
    return 1.0 / (1.0 + np.exp(-np.clip(a * _logit(probabilities) + b, -30, 30)))


def rogan_gladen(observed_rate: float, sensitivity: float, specificity: float) -> float:
    """The true positive rate implied by an observed one and the judge's sensitivity and specificity (Rogan and
    Gladen 1978), clipped to [0, 1]. NaN when any input is NaN or the judge is no better than chance
    (``Se + Sp <= 1``: the correction divides by ``Se + Sp − 1``)."""
    if any(math.isnan(v) for v in (observed_rate, sensitivity, specificity)):
        return math.nan
    informedness = sensitivity + specificity - 1.0
    if informedness <= 0:
        return math.nan
    return float(min(1.0, max(0.0, (observed_rate + specificity - 1.0) / informedness)))

"""Metrics of a binary success predictor, and the error-vs-training-steps plot (the paper's Fig. 6). numpy and scipy only.

All functions take labels ``y`` (0/1, any integer or bool dtype) and predicted probabilities ``p`` in [0, 1], both ``(N,)``.
A metric that is undefined for the data (ROC AUC with one class present, anything on zero samples) is ``nan``; use
:func:`json_safe` before ``json.dumps`` so it prints as ``null``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import rankdata

DEFAULT_THRESHOLD = 0.5
DEFAULT_BINS = 10


def _check(y: ArrayLike, p: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    ya = np.asarray(y).reshape(-1)
    pa = np.asarray(p, dtype=np.float64).reshape(-1)
    if ya.shape != pa.shape:
        raise ValueError(f"labels {ya.shape} and predictions {pa.shape} differ in length")
    if ya.size and not np.all((ya == 0) | (ya == 1)):
        raise ValueError("labels must be 0 or 1")
    if pa.size and (not np.all(np.isfinite(pa)) or pa.min() < 0 or pa.max() > 1):
        raise ValueError("predictions must be probabilities in [0, 1]")
    return ya.astype(np.int64), pa


def error_rate(y: ArrayLike, p: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD) -> float:
    ya, pa = _check(y, p)
    if ya.size == 0:
        return math.nan
    return float(np.mean((pa >= threshold).astype(np.int64) != ya))


def balanced_accuracy(y: ArrayLike, p: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD) -> float:
    """Mean of the true-positive and true-negative rates; the rate of a class that is absent is left out."""
    ya, pa = _check(y, p)
    pred = pa >= threshold
    rates = [float(np.mean(pred[ya == c] == bool(c))) for c in (0, 1) if np.any(ya == c)]
    return float(np.mean(rates)) if rates else math.nan


def roc_auc(y: ArrayLike, p: ArrayLike) -> float:
    """Area under the ROC curve (Mann-Whitney U with average ranks for ties); nan unless both classes are present."""
    ya, pa = _check(y, p)
    n_pos = int(ya.sum())
    n_neg = int(ya.size - n_pos)
    if n_pos == 0 or n_neg == 0:
        return math.nan
    ranks = rankdata(pa)
    return float((ranks[ya == 1].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def calibration_error(y: ArrayLike, p: ArrayLike, *, n_bins: int = DEFAULT_BINS) -> float:
    """Expected calibration error: |mean prediction - success rate| per equal-width probability bin, weighted by bin size."""
    ya, pa = _check(y, p)
    if ya.size == 0:
        return math.nan
    bins = np.minimum((pa * n_bins).astype(np.int64), n_bins - 1)
    total = 0.0
    for b in range(n_bins):
        m = bins == b
        if np.any(m):
            total += float(m.sum()) * abs(float(pa[m].mean()) - float(ya[m].mean()))
    return total / ya.size


def brier_score(y: ArrayLike, p: ArrayLike) -> float:
    ya, pa = _check(y, p)
    return float(np.mean((pa - ya) ** 2)) if ya.size else math.nan


def classification_metrics(
    y: ArrayLike, p: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD, n_bins: int = DEFAULT_BINS
) -> dict[str, Any]:
    """``n``, ``positives``, ``error_rate``, ``accuracy``, ``balanced_accuracy``, ``roc_auc``, ``calibration_error``, ``brier``,
    ``true_positive_rate``, ``true_negative_rate``, ``threshold``."""
    ya, pa = _check(y, p)
    pred = pa >= threshold
    err = error_rate(ya, pa, threshold=threshold)
    return {
        "n": int(ya.size),
        "positives": int(ya.sum()),
        "error_rate": err,
        "accuracy": 1.0 - err if ya.size else math.nan,
        "balanced_accuracy": balanced_accuracy(ya, pa, threshold=threshold),
        "roc_auc": roc_auc(ya, pa),
        "calibration_error": calibration_error(ya, pa, n_bins=n_bins),
        "brier": brier_score(ya, pa),
        "true_positive_rate": float(np.mean(pred[ya == 1])) if np.any(ya == 1) else math.nan,
        "true_negative_rate": float(np.mean(~pred[ya == 0])) if np.any(ya == 0) else math.nan,
        "threshold": float(threshold),
    }


def evaluate_predictions(
    y: ArrayLike,
    p: ArrayLike,
    *,
    tasks: Sequence[str] | NDArray[Any] | None = None,
    task_y: ArrayLike | None = None,
    task_p: ArrayLike | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    n_bins: int = DEFAULT_BINS,
) -> dict[str, Any]:
    """Grasp-success metrics over all samples (top level), plus ``per_task``: for each task name the grasp metrics of its
    attempts and, where ``task_y``/``task_p`` are given, the task-success metrics over the attempts that carry a task label
    (``task_y`` NaN or negative = no label). The empty task name ``""`` groups attempts without a task."""
    out = classification_metrics(y, p, threshold=threshold, n_bins=n_bins)
    ya = np.asarray(y).reshape(-1)
    pa = np.asarray(p, dtype=np.float64).reshape(-1)
    ty = None if task_y is None else np.asarray(task_y, dtype=np.float64).reshape(-1)
    tp = None if task_p is None else np.asarray(task_p, dtype=np.float64).reshape(-1)
    for name, arr in (("task_y", ty), ("task_p", tp)):
        if arr is not None and arr.shape != ya.shape:
            raise ValueError(f"{name} has {arr.shape[0]} values for {ya.shape[0]} samples")
    if ty is not None and tp is not None:
        labelled = np.isfinite(ty) & (ty >= 0)
        out["task_success"] = classification_metrics(ty[labelled].astype(np.int64), tp[labelled], threshold=threshold, n_bins=n_bins)
    if tasks is not None:
        names = np.asarray(["" if t is None else str(t) for t in tasks])
        if names.shape != ya.shape:
            raise ValueError(f"tasks has {names.shape[0]} names for {ya.shape[0]} samples")
        per: dict[str, Any] = {}
        for name in sorted(set(names.tolist())):
            m = names == name
            entry: dict[str, Any] = {"grasp_success": classification_metrics(ya[m], pa[m], threshold=threshold, n_bins=n_bins)}
            if ty is not None and tp is not None:
                lab = m & np.isfinite(ty) & (ty >= 0)
                entry["task_success"] = classification_metrics(ty[lab].astype(np.int64), tp[lab], threshold=threshold,
                                                                n_bins=n_bins)
            per[name] = entry
        out["per_task"] = per
    return out


def json_safe(obj: Any) -> Any:
    """``obj`` with nan/inf floats replaced by None and numpy scalars/arrays turned into Python values (for json.dumps)."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ------------------------------------------------------------------------------------------------------------------------------
# The error-vs-steps plot, as a self-contained SVG (no plotting dependency; renders in browsers and in GitHub markdown).

_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f", "#bcbd22")


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not hi > lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.floor(lo / step) * step
    ticks = []
    t = start
    while t <= hi + step * 1e-9:
        if t >= lo - step * 1e-9:
            ticks.append(round(t, 10))
        t += step
    return ticks


def error_plot_svg(
    curves: Mapping[str, Sequence[tuple[float, float]]],
    *,
    title: str = "Error rate vs training steps",
    xlabel: str = "training steps",
    ylabel: str = "validation error rate",
    width_px: int = 640,
    height_px: int = 400,
) -> str:
    """An SVG line plot: one line per curve name, each a sequence of (step, error) points. Non-finite points are dropped."""
    clean = {k: [(float(x), float(y)) for x, y in v if math.isfinite(float(x)) and math.isfinite(float(y))] for k, v in curves.items()}
    pts = [pt for v in clean.values() for pt in v]
    if not pts:
        raise ValueError("nothing to plot: every curve is empty")
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    x_lo, x_hi = min(0.0, min(xs)), max(xs) if max(xs) > 0 else 1.0
    y_lo, y_hi = 0.0, max(ys) * 1.1 if max(ys) > 0 else 1.0
    left, right, top, bottom = 70, 20, 40, 55
    pw, ph = width_px - left - right, height_px - top - bottom

    def sx(x: float) -> float:
        return left + (x - x_lo) / (x_hi - x_lo) * pw

    def sy(y: float) -> float:
        return top + ph - (y - y_lo) / (y_hi - y_lo) * ph

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height_px}" viewBox="0 0 {width_px} {height_px}" '
        'font-family="sans-serif" font-size="12">',
        f'<rect width="{width_px}" height="{height_px}" fill="white"/>',
        f'<text x="{width_px / 2}" y="22" text-anchor="middle" font-size="14">{escape(title)}</text>',
        f'<line x1="{left}" y1="{top + ph}" x2="{left + pw}" y2="{top + ph}" stroke="black"/>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + ph}" stroke="black"/>',
    ]
    for t in _nice_ticks(x_lo, x_hi):
        parts.append(f'<line x1="{sx(t):.1f}" y1="{top + ph}" x2="{sx(t):.1f}" y2="{top + ph + 5}" stroke="black"/>')
        parts.append(f'<text x="{sx(t):.1f}" y="{top + ph + 18}" text-anchor="middle">{t:g}</text>')
    for t in _nice_ticks(y_lo, y_hi):
        parts.append(f'<line x1="{left}" y1="{sy(t):.1f}" x2="{left + pw}" y2="{sy(t):.1f}" stroke="#e0e0e0"/>')
        parts.append(f'<text x="{left - 6}" y="{sy(t) + 4:.1f}" text-anchor="end">{t:g}</text>')
    parts.append(f'<text x="{left + pw / 2}" y="{height_px - 12}" text-anchor="middle">{escape(xlabel)}</text>')
    parts.append(f'<text x="16" y="{top + ph / 2}" text-anchor="middle" transform="rotate(-90 16 {top + ph / 2})">'
                 f'{escape(ylabel)}</text>')
    for i, (name, points) in enumerate(clean.items()):
        colour = _COLOURS[i % len(_COLOURS)]
        if points:
            path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in sorted(points))
            parts.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>')
            parts.extend(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="2.5" fill="{colour}"/>' for x, y in points)
        ly = top + 14 + 16 * i
        parts.append(f'<line x1="{left + pw - 170}" y1="{ly - 4}" x2="{left + pw - 150}" y2="{ly - 4}" stroke="{colour}" '
                     'stroke-width="2"/>')
        parts.append(f'<text x="{left + pw - 144}" y="{ly}">{escape(name)}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def write_error_plot(path: str | Path, curves: Mapping[str, Sequence[tuple[float, float]]], **kwargs: Any) -> Path:
    """Write :func:`error_plot_svg` to ``path`` (an ``.svg`` file); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(error_plot_svg(curves, **kwargs), encoding="utf-8")
    return out

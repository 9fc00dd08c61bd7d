"""Confidence intervals across seeds (docs/algorithm.md, "Metrics": every figure with its 95% CI).

The unit of replication is the training seed: a figure is the mean over seeds of a
per-seed quantity, and its interval is the percentile bootstrap of that mean
(Efron and Tibshirani 1993, ch. 13), resampling seeds with replacement.
"""

from __future__ import annotations

import math

import numpy as np


def bootstrap_ci(values, confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0):
    """Percentile bootstrap of the mean over axis 0: returns ``(mean, lo, hi)``.

    ``values`` has the seeds on axis 0 and any trailing axes (agents, teams, ...);
    each trailing entry gets its own interval, from the same resamples of the seeds.
    Deterministic given ``seed``. With one seed every resample is that seed, so the
    interval degenerates to ``lo = hi = mean``: zero width, which says nothing about
    the spread (report the number of seeds next to it). A column holding NaN or inf
    gets a NaN interval (and its plain mean). Scalars come back for 1-D input, arrays of the trailing shape otherwise.
    """
    x = np.asarray(values, np.float64)
    if x.ndim == 0 or x.shape[0] == 0:
        raise ValueError(f"values needs at least one seed on axis 0, got shape {x.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    n = x.shape[0]
    rng = np.random.default_rng(seed)
    # drawing n seeds with replacement = multinomial counts; one matmul gives every resample's mean
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=n_resamples)  # (R, n)
    flat = x.reshape(n, -1)
    finite = np.isfinite(flat).all(axis=0)
    # a column with NaN or inf has no interval; zero it for the matmul, then mark it NaN
    means = counts @ np.where(finite, flat, 0.0) / n  # (R, M)
    alpha = 1.0 - confidence
    lo, hi = np.percentile(means, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    lo, hi = np.where(finite, lo, np.nan), np.where(finite, hi, np.nan)
    with np.errstate(invalid="ignore"):  # inf - inf in a non-finite column: NaN is the answer
        mean = flat.mean(axis=0)
    shape = x.shape[1:]
    if not shape:
        return float(mean[0]), float(lo[0]), float(hi[0])
    return mean.reshape(shape), lo.reshape(shape), hi.reshape(shape)


def json_float(v) -> float | None:
    """A float for JSON: NaN and infinities (not valid JSON) become None."""
    v = float(v)
    return v if math.isfinite(v) else None


def summarise(values, n_resamples: int = 10_000, seed: int = 0) -> dict:
    """``{"mean": m, "ci95": [lo, hi], "per_seed": [...]}`` of one per-seed quantity (1-D), 95% CI.

    Plain floats (None for NaN/inf), ready for ``json.dump``.
    """
    x = np.asarray(values, np.float64)
    if x.ndim != 1:
        raise ValueError(f"summarise takes one value per seed (1-D), got shape {x.shape}")
    mean, lo, hi = bootstrap_ci(x, 0.95, n_resamples, seed)
    return {"mean": json_float(mean), "ci95": [json_float(lo), json_float(hi)], "per_seed": [json_float(v) for v in x]}

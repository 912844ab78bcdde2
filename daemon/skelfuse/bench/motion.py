"""Error by how fast the joint truly moves, and the time lag of a trajectory (issue "fast
motion"): pure functions over arrays, for the accuracy benchmark.

Every observation of a run is a sample: the joint's true speed at its capture time (from
the truth of the same camera's frames before and after it), the error of each estimate
(a camera's latest report held, fused ``paper``, fused ``improved``) against the truth, and
whether the estimate had the joint at all (coverage: a method must not win a band by
leaving its fast joints out). The lag is the delay that, applied to the truth, brings it
closest to the estimate: what a fused trajectory trails the hand by.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

MAX_SPEED_M_S = 10.0
"""Faster than this the truth jumped (a scripted task switching poses), it did not move: such
samples are in no band (``distribution`` counts them)."""
BANDS: tuple[tuple[float, float], ...] = ((0.0, 0.5), (0.5, 1.5), (1.5, 3.0), (3.0, MAX_SPEED_M_S))
"""True joint speed bands, m/s."""
MAX_LAG_S = 0.25
LAG_STEP_S = 0.005


def band_label(band: tuple[float, float]) -> str:
    return f"{band[0]:g}-{band[1]:g} m/s"


def true_speed(times: F64, cameras: Sequence[str], truth: F64) -> F64:
    """``(N, J)`` true speed (m/s) of each joint at each observation: the central difference
    of the truth over the same camera's previous and next frames (one-sided at the ends)."""
    speed = np.full((truth.shape[0], truth.shape[1]), np.nan)
    cams = np.asarray(cameras)
    for cam in np.unique(cams):
        idx = np.flatnonzero(cams == cam)
        idx = idx[np.argsort(times[idx], kind="stable")]
        if idx.size < 2:
            continue
        before = np.concatenate([idx[:1], idx[:-1]])
        after = np.concatenate([idx[1:], idx[-1:]])
        dt = times[after] - times[before]
        step = np.linalg.norm(truth[after] - truth[before], axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            speed[idx] = np.where(dt[:, None] > 0, step / dt[:, None], np.nan)
    return speed


def by_band(error: F64, speed: F64, counts: NDArray[np.bool_]) -> dict[str, dict[str, Any]]:
    """Per band: mean error (cm) where the estimate had the joint, the samples, and the
    coverage (share of the band's samples with the joint). Arrays flattened alike;
    ``counts`` marks the samples that count at all."""
    out: dict[str, dict[str, Any]] = {}
    for band in BANDS:
        sel = counts & (speed >= band[0]) & (speed < band[1])
        had = sel & np.isfinite(error)
        n = int(sel.sum())
        out[band_label(band)] = {
            "error_cm": float(error[had].mean() * 100.0) if had.any() else math.nan,
            "n": n,
            "coverage": float(had.sum() / n) if n else math.nan,
        }
    return out


def lag_s(times: F64, estimate: F64, truth: F64, moving: NDArray[np.bool_]) -> float:
    """The delay (s, 0..``MAX_LAG_S``) of ``estimate`` ``(N, 3)`` behind ``truth`` ``(N, 3)``:
    the shift of the truth (interpolated over the observations' capture times) that gives
    the least mean error over the ``moving`` samples with an estimate. NaN when there are
    too few (under 20)."""
    use = moving & np.isfinite(estimate).all(axis=1)
    if use.sum() < 20:
        return math.nan
    order = np.argsort(times, kind="stable")
    t_sorted, truth_sorted = times[order], truth[order]
    best, best_err = math.nan, math.inf
    for lag in np.arange(0.0, MAX_LAG_S + 1e-9, LAG_STEP_S):
        at = times[use] - lag
        shifted = np.stack([np.interp(at, t_sorted, truth_sorted[:, k]) for k in range(3)], axis=1)
        err = float(np.linalg.norm(estimate[use] - shifted, axis=1).mean())
        if err < best_err:
            best, best_err = float(lag), err
    return best


def distribution(speed: F64, counts: NDArray[np.bool_]) -> dict[str, float]:
    """Share of the counted samples in each band, and of the jumps (over the last band)."""
    total = int((counts & np.isfinite(speed)).sum())
    edges = [*BANDS, (MAX_SPEED_M_S, math.inf)]
    out = {
        band_label(b): float((counts & (speed >= b[0]) & (speed < b[1])).sum() / total)
        if total
        else math.nan
        for b in edges[:-1]
    }
    jumps = float((counts & (speed >= MAX_SPEED_M_S)).sum() / total) if total else math.nan
    return out | {"jumps": jumps}

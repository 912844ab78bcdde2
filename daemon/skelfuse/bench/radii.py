"""``skelfuse bench radii``: calibrate and check the joints' radii (issue "availability").

The fuser reports with every fused joint a radius that bounds its error (``FusedFrame
.radius``): the larger of ``radius_scale`` x the root-sum-square of the root's and its
chain's links' errors plus fixed bounds, and the cameras' views' reach (torso joints);
plus the approach speed x the age of the joint's oldest data. This benchmark runs
the fuser (the improved mode, two simulated cameras, MediaPipe-2D tracking) over motions
the safety benchmark does not use (its own seeds: the static and dynamic tasks, walking
through the cell, the CMU clips of ``shared/data/mocap``), with the given parameters (the
need below does not depend on their scales), and compares every valid frame's vouched
joints with the truth at the frame's time:

- per frame the scale it would need for every true joint to lie within its radius, and
  the scale the fuser used at the skeleton's pace (:mod:`skelfuse.fusion.pace`);
- ``radius_scale`` calibrated as that need's 99.9th percentile, rounded up to a tenth (the
  goal is 99.9 % of whole-body frames); ``radius_scale_slow`` as the largest need of the
  frames the fuser judged slow (every one of them covered), rounded up to a tenth;
- **coverage** at the configured scales (each frame at the scale the fuser used) and at
  the calibrated ones: the share of whole-body frames in which every vouched true joint
  lies within its radius, per speed band of the frame's fastest true joint and per pace
  (slow, between, full scale);
- the radii's size (median per joint), the price of the coverage.

Writes ``radii.json`` and ``radii.png`` (the need's distribution against both scales, the
coverage per speed band and per pace).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.bench import motion as speed_bands
from skelfuse.bench._report import Progress, in_processes, table, write_json
from skelfuse.bench.accuracy import DEFAULT_MOCAP
from skelfuse.fusion.fuser import CameraModel, Fuser
from skelfuse.fusion.params import IMPROVED, FusionParams
from skelfuse.sim import tasks
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.skeleton import JOINT_SPEED_M_S, Joint

F64 = NDArray[np.float64]
SEED = 7001
"""The motions' seeds start here (the safety benchmark's start at 0)."""
COVERAGE_GOAL = 0.999
"""The share of whole-body frames to cover; the scale is calibrated at this quantile."""


def motions(
    quick: bool, mocap: Path | None = DEFAULT_MOCAP, seed: int = SEED
) -> list[tasks.Motion]:
    """The calibration motions (``quick``: a short one of each kind; ``seed``: another
    draw of the same motions, to check that a scale calibrated on :data:`SEED` holds)."""
    rng = np.random.default_rng(seed)
    scale = 1 if quick else 3
    out = [
        tasks.static_task(1 if quick else 3, (2, 5, 7) if quick else tuple(range(1, 9)), seed=seed),
        tasks.dynamic_task(1 if quick else 4, 0 if quick else 2, seed=seed + 1),
    ]
    pts = [(-1.2, 2.2), (0.8, 1.3), (0.2, 0.9), (-0.8, 1.5)] * scale
    out.append(tasks.walk_motion("walk", pts, [1.0, 0.5, 1.5, 0.5] * scale, rng, 1.3))
    if mocap is not None and mocap.is_dir():
        for p in sorted(mocap.glob("*.bvh"))[: 1 if quick else None]:
            m = tasks.bvh_task(p, seed=seed + 2)
            out.append(m.window(0, int(6 * tasks.RATE_HZ)) if quick else m)
    return out


def _need(frame_err: F64, chain: F64, prior: F64, view: F64, age_term: F64) -> float:
    """The scale a frame needs: every vouched joint within ``max(scale x chain + prior,
    view) + age term`` (a joint that the view's reach covers needs none)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        beyond = frame_err - age_term - prior
        need = np.where(frame_err <= view + age_term, 0.0, beyond / chain)
    need = need[np.isfinite(need)]
    return float(max(need.max(initial=0.0), 0.0))


Scored = tuple[
    list[float], list[float], list[float], dict[str, list[tuple[float, float, float, float, float]]]
]


def score(motion: tasks.Motion, params: FusionParams, seed: int) -> Scored:
    """Per valid frame of one motion: the scale needed, the fastest true joint speed and
    the scale the fuser used at its pace; per joint its (chain error, prior bound, views'
    reach, age term) in metres."""
    cell = SimCell(cameras=tuple(default_cameras(2)))
    run = simulate(motion, cell, ["mediapipe_2d"], ["improved"], seed=seed)[
        ("mediapipe_2d", "improved")
    ]
    cams = [CameraModel(c.name, c.to_world) for c in cell.cameras]
    fuser = Fuser(cams, params)
    truth = np.array(run.truth)
    times = np.array([o.t for o in run.observations])
    speed = speed_bands.true_speed(times, [o.camera for o in run.observations], truth)
    needs, speeds, used = [], [], []
    radii: dict[str, list[tuple[float, float, float, float, float]]] = {j.key: [] for j in Joint}
    for i, obs in enumerate(run.observations):
        frame = fuser.push(obs)
        if not frame.valid or frame.joint_err is None or frame.joint_t is None:
            continue
        vouched = frame.vouched() & np.isfinite(truth[i]).all(axis=1)
        if not vouched.any():
            continue
        err = np.linalg.norm(frame.joints - truth[i], axis=1)
        age = JOINT_SPEED_M_S * np.maximum(frame.t - frame.joint_t, 0.0)
        chain, prior, view, scale = fuser.error_parts()
        used.append(scale)
        needs.append(
            _need(err[vouched], chain[vouched], prior[vouched], view[vouched], age[vouched])
        )
        s = speed[i][vouched]
        s = s[np.isfinite(s)]
        speeds.append(float(s.max()) if s.size else math.nan)
        for j in np.flatnonzero(vouched):
            radii[Joint(int(j)).key].append(
                (float(chain[j]), float(prior[j]), float(view[j]), float(age[j]), scale)
            )
    return needs, speeds, used, radii


def _share(covered: NDArray[np.bool_], sel: NDArray[np.bool_]) -> dict[str, Any]:
    return {
        "frames": int(sel.sum()),
        "coverage": float(covered[sel].mean()) if sel.any() else math.nan,
    }


def _coverage(needs: F64, speeds: F64, scale: F64 | float) -> dict[str, Any]:
    """Whole-body coverage at ``scale`` (one, or per frame), overall and per speed band."""
    covered = needs <= scale
    out: dict[str, Any] = {"all": float(covered.mean()) if covered.size else math.nan}
    for band in speed_bands.BANDS:
        out[speed_bands.band_label(band)] = _share(
            covered, (speeds >= band[0]) & (speeds < band[1])
        )
    return out


def _paces(used: F64, params: FusionParams) -> dict[str, NDArray[np.bool_]]:
    """The frames by the scale the fuser used: the slow one, between, the full one."""
    slow = used <= params.radius_scale_slow
    full = used >= params.radius_scale
    return {"slow": slow & ~full, "between": ~slow & ~full, "full": full}


def _scales(used: F64, params: FusionParams, slow_scale: float, full_scale: float) -> F64:
    """The scale each frame gets with other slow and full scales at the same pace (the
    fuser's scale is linear in the pace between the two)."""
    lo, hi = params.radius_scale_slow, params.radius_scale
    share = np.clip((used - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.ones_like(used)
    out: F64 = slow_scale + share * (full_scale - slow_scale)
    return np.minimum(out, full_scale)


def run(
    out_dir: Path,
    quick: bool = False,
    params: FusionParams = IMPROVED,
    seed: int = SEED,
    jobs: int = 1,
) -> dict[str, Any]:
    """Score the calibration motions (drawn with ``seed``; in ``jobs`` processes, the
    figures do not depend on it), calibrate, write JSON + PNG."""
    ms = motions(quick, seed=seed)
    progress = Progress("radii", len(ms))
    needs: list[float] = []
    speeds: list[float] = []
    scales: list[float] = []
    radii: dict[str, list[tuple[float, float, float, float, float]]] = {j.key: [] for j in Joint}
    per_motion = {}
    scored = in_processes(
        score,
        jobs,
        ms,
        [params] * len(ms),
        [seed + 10 + k for k in range(len(ms))],
        done=lambda k, nsr: progress.step(f"{ms[k].name}: {len(nsr[0])} frames"),
    )
    for m, (n, s, u, r) in zip(ms, scored, strict=True):
        needs += n
        speeds += s
        scales += u
        for key, v in r.items():
            radii[key] += v
        per_motion[m.name] = {
            "frames": len(n),
            "coverage": float(np.mean(np.array(n) <= np.array(u))) if n else math.nan,
        }
    need = np.array(needs)
    speed = np.array(speeds)
    used = np.array(scales)
    paces = _paces(used, params)
    slow_cal, full_cal = calibrate(need, used, paces["slow"], params)
    at_calibrated = _scales(used, params, slow_cal, full_cal)
    data: dict[str, Any] = {
        "frames": int(need.size),
        "configured_scale": params.radius_scale,
        "configured_slow_scale": params.radius_scale_slow,
        "calibrated_scale": full_cal,
        "calibrated_slow_scale": slow_cal,
        "coverage_goal": COVERAGE_GOAL,
        "coverage_configured": _coverage(need, speed, used),
        "coverage_calibrated": _coverage(need, speed, at_calibrated),
        "coverage_per_pace": {k: _share(need <= used, sel) for k, sel in paces.items()},
        "need_quantiles": {
            q: float(np.quantile(need, float(q))) if need.size else math.nan
            for q in ("0.5", "0.9", "0.99", "0.999")
        },
        "median_radius_m": {
            key: float(np.median([max(u * c + p, w) + a for c, p, w, a, u in v])) if v else math.nan
            for key, v in radii.items()
        },
        "motions": per_motion,
    }
    cov: dict[str, Any] = data["coverage_configured"]
    rows = [[b, cov[b]["frames"], f"{100 * cov[b]['coverage']:.2f} %"] for b in cov if b != "all"]
    pace = data["coverage_per_pace"]
    rows += [
        [f"pace: {k} scale", v["frames"], f"{100 * v['coverage']:.2f} %"] for k, v in pace.items()
    ]
    print(table(["fastest joint / pace", "frames", "coverage"], rows))
    print(
        f"\n{need.size} frames; coverage at radius_scale {params.radius_scale} "
        f"(slow {params.radius_scale_slow}): {100 * cov['all']:.3f} % "
        f"(goal {100 * COVERAGE_GOAL:.1f} %); calibrated radius_scale: {full_cal}, "
        f"radius_scale_slow: {slow_cal}"
    )
    write_json(out_dir / "radii.json", data)
    _plot(out_dir / "radii.png", need, cov, pace, params)
    print(f"wrote {out_dir / 'radii.json'} and {out_dir / 'radii.png'}")
    return data


def calibrate(
    need: F64, used: F64, slow: NDArray[np.bool_], params: FusionParams
) -> tuple[float, float]:
    """``(slow scale, full scale)``: the slow one the largest need of the slow frames
    (each of them covered), the full one the least that then covers
    :data:`COVERAGE_GOAL` of all frames; both rounded up to a tenth (NaN: no frames)."""
    if not need.size:
        return math.nan, math.nan
    slow_scale = math.ceil(float(need[slow].max(initial=0.0)) * 10.0 - 1e-9) / 10.0
    full = max(slow_scale, math.ceil(float(np.quantile(need, COVERAGE_GOAL)) * 10.0) / 10.0)
    while np.mean(need <= _scales(used, params, slow_scale, full)) < COVERAGE_GOAL:
        full = round(full + 0.1, 1)
    return slow_scale, full


def _plot(
    path: Path,
    need: F64,
    coverage: dict[str, Any],
    pace: dict[str, Any],
    params: FusionParams,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
    if need.size:
        a.hist(np.minimum(need, 5.0), bins=100, color="tab:blue")
    a.axvline(params.radius_scale, color="k", lw=1, label=f"radius_scale {params.radius_scale:g}")
    a.axvline(
        params.radius_scale_slow,
        color="tab:orange",
        lw=1,
        label=f"radius_scale_slow {params.radius_scale_slow:g}",
    )
    a.set_xlabel("scale a frame needs (every joint within its radius; 5: 5 or more)")
    a.set_ylabel("frames")
    a.set_yscale("log")
    a.legend(fontsize=8)
    for ax, shares, xlabel in (
        (b, coverage, "fastest true joint"),
        (c, pace, "the fuser's pace (the scale it used)"),
    ):
        bars = [(k, v) for k, v in shares.items() if k != "all" and v["frames"]]
        values = [100.0 * v["coverage"] for _, v in bars]
        ax.bar([f"{k}\n{v['frames']} frames" for k, v in bars], values, color="tab:green")
        ax.axhline(100 * COVERAGE_GOAL, color="k", lw=1, ls="--", label="goal 99.9 %")
        ax.set_ylim(min([99.0, *values]) - 0.5, 100.05)
        ax.set_ylabel("whole-body frames covered (%)")
        ax.set_xlabel(xlabel)
        ax.tick_params(axis="x", labelsize=7)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)

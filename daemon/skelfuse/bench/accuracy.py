"""The accuracy benchmark: the paper's static and dynamic tasks and real-motion clips in
the simulated cell, for each tracker mode (Tables 3, 4 and 5, Fig. 9).

For every sample that counts, the wrist error (cm) of: each camera alone (its latest
report held), the per-joint mean of the cameras, the best single camera chosen with
hindsight (the one with the lowest mean), fused ``paper`` and fused ``improved``; and the
mean error over all upper-body joints. Camera-alone and mean rows use the same lifting
as the fused row they sit beside (``paper``: depth as read; ``improved``: the limb's
centre). All methods are scored on the same samples.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.bench import motion as speed_bands
from skelfuse.bench._report import Progress, table, write_json
from skelfuse.fusion.fuser import CameraModel, Fuser
from skelfuse.fusion.params import FusionParams, preset
from skelfuse.sim import tasks
from skelfuse.sim.cell import SimCell, SimRun, simulate
from skelfuse.sim.tracker import TRACKERS
from skelfuse.skeleton import Joint, derive_joints

F64 = NDArray[np.float64]
CHAIN = np.arange(9)  # pelvis .. right wrist: the joints the fused chain produces
MOTION_JOINTS = {
    "wrist": [Joint.LEFT_WRIST, Joint.RIGHT_WRIST],
    "elbow": [Joint.LEFT_ELBOW, Joint.RIGHT_ELBOW],
}
"""The joints whose error is broken down by true speed."""
DEFAULT_MOCAP = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "mocap" / "cmu"


@dataclass(frozen=True, slots=True)
class Job:
    """One slice of the benchmark that runs in its own process."""

    task: str
    """``static``, ``dynamic`` or ``bvh``."""
    label: str
    positions: tuple[int, ...] = ()
    touches: int = 0
    cycles: tuple[int, int] = (0, 0)
    path: str = ""
    max_seconds: float = 0.0


def plan(quick: bool, touches: int, cycles: tuple[int, int], mocap: Path | None) -> list[Job]:
    """The jobs of a run; ``quick`` is a small smoke run for tests."""
    if quick:
        jobs = [
            Job("static", "static", (4, 8), touches=1),
            Job("dynamic", "dynamic", cycles=(1, 0)),
        ]
    else:
        jobs = [
            Job("static", "static 1-4", (1, 2, 3, 4), touches=touches),
            Job("static", "static 5-8", (5, 6, 7, 8), touches=touches),
            Job("dynamic", "dynamic", cycles=cycles),
        ]
    if mocap is not None and mocap.is_dir():
        for p in sorted(mocap.glob("*.bvh"))[: 1 if quick else None]:
            jobs.append(Job("bvh", f"bvh {p.stem}", path=str(p), max_seconds=4.0 if quick else 0.0))
    return jobs


def _motion(job: Job, seed: int) -> tasks.Motion:
    if job.task == "static":
        return tasks.static_task(job.touches, job.positions, seed=seed)
    if job.task == "dynamic":
        return tasks.dynamic_task(job.cycles[0], job.cycles[1], seed=seed)
    m = tasks.bvh_task(Path(job.path), seed=seed)
    if job.max_seconds > 0:
        m = m.window(0, int(job.max_seconds * tasks.RATE_HZ))
    return m


def _world(cam: CameraModel, joints: F64) -> F64:
    return derive_joints(joints @ cam.to_world[:3, :3].T + cam.to_world[:3, 3])


def ablations() -> dict[str, tuple[FusionParams, str]]:
    """``improved`` with one of its parts taken out at a time: (fusion params, lifting)."""
    imp = preset("improved")
    return {
        "improved (all parts)": (imp, "improved"),
        "- centre correction in lifting": (imp, "paper"),
        "- camera agreement": (replace(imp, agree_angle_rad=0.0), "improved"),
        "- fused rate gate": (replace(imp, fused_rate_rad_s=0.0), "improved"),
        "- mirror gate": (replace(imp, mirror_gate=False), "improved"),
        "- extrapolation limit": (replace(imp, max_extrapolation_s=0.0), "improved"),
        "- root from sure joints only": (replace(imp, root_sure_joints_only=False), "improved"),
        "- torso vote for the root": (replace(imp, root_torso_votes=0), "improved"),
        "- hip width check": (replace(imp, max_hip_width_m=0.0), "improved"),
        "- trunk length check": (replace(imp, trunk_length_check=False), "improved"),
        "- shoulder width gate": (replace(imp, shoulder_width_gate=0.0), "improved"),
        "- lone camera's slower trunk gate": (replace(imp, lone_torso_rate_rad_s=0.0), "improved"),
        "- rate gates from the last accepted frame": (
            replace(imp, rates_from_accepted=False),
            "improved",
        ),
        "- lone camera's fresh-chain votes": (
            replace(imp, root_fresh_chains_only=False),
            "improved",
        ),
        "- root confirmed by a second frame": (replace(imp, root_confirm=False), "improved"),
        "- lone camera's links from sure joints": (replace(imp, links_sure_only=False), "improved"),
        "- root velocity kept while extrapolated": (
            replace(imp, root_decay_rate_per_s=imp.decay_rate_per_s),
            "improved",
        ),
        "- root from all joints": (replace(imp, root_from_all_joints=False), "improved"),
        "- outlier gate": (replace(imp, outlier_gate_m=0.0), "improved"),
        "- confidence": (replace(imp, use_confidence=False), "improved"),
        "- root jump gate": (replace(imp, root_jump_gate_m=0.0), "improved"),
        "- depth-step weights": (replace(imp, root_step_scale_m=0.0), "improved"),
        "- adaptive smoothing": (replace(imp, smoother="butterworth_abg"), "improved"),
        "- length gate 20 % (paper 50 %)": (replace(imp, length_gate=0.5), "improved"),
        "- per-link length capture": (
            replace(imp, lengths=replace(imp.lengths, per_link=False)),
            "improved",
        ),
        "+ blending (tried, left off)": (replace(imp, blend_angle_rad=0.35), "improved"),
        "+ newest candidates only (tried, left off)": (
            replace(imp, newest_window_s=0.02),
            "improved",
        ),
    }


def _fused_joints(runs: SimRun, cams: list[CameraModel], params: FusionParams) -> F64:
    fuser = Fuser(cams, params)
    out = np.full((len(runs.observations), 9, 3), np.nan)
    for i, obs in enumerate(runs.observations):
        frame = fuser.push(obs)
        if frame.valid:
            out[i] = frame.joints[:9]
    return out


def evaluate(
    motion: tasks.Motion,
    runs: dict[str, SimRun],
    cams: list[CameraModel],
    ablation: bool = False,
) -> dict[str, Any]:
    """Score every method of one tracker on one motion. ``runs`` maps lifting -> run."""
    by_name = {c.name: c for c in cams}
    staleness = preset("paper").staleness_s
    methods: dict[str, list[float]] = {}
    joints_err: dict[str, list[float]] = {}
    position: list[int] = []
    series: dict[str, list[float]] = {}
    per_line: dict[str, dict[str, F64]] = {}
    valid_lines: NDArray[np.bool_] | None = None
    for lifting, run in runs.items():
        fuser = Fuser(cams, preset("paper" if lifting == "paper" else "improved"))
        last = {c.name: np.full((9, 3), np.nan) for c in cams}
        last_t = {c.name: -np.inf for c in cams}
        n = len(run.observations)
        out: dict[str, F64] = {k: np.full((n, 9, 3), np.nan) for k in [*last, "mean", "fused"]}
        for i, obs in enumerate(run.observations):
            frame = fuser.push(obs)
            w = _world(by_name[obs.camera], obs.joints)[:9]
            seen = np.all(np.isfinite(w), axis=1)
            last[obs.camera][seen] = w[seen]
            last_t[obs.camera] = obs.t
            for c in last:
                out[c][i] = last[c]
            fresh = [last[c] for c in last if obs.t - last_t[c] < staleness]
            stack = np.array(fresh if fresh else list(last.values()))
            with np.errstate(invalid="ignore"), np.testing.suppress_warnings() as sup:
                sup.filter(RuntimeWarning)
                out["mean"][i] = np.nanmean(stack, axis=0)
            if frame.valid:
                out["fused"][i] = frame.joints[:9]
        per_line[lifting] = out
        ok: NDArray[np.bool_] = np.asarray(np.isfinite(out["fused"][:, :, 0]).all(axis=1))
        valid_lines = ok if valid_lines is None else valid_lines & ok
    assert valid_lines is not None
    first = next(iter(runs.values()))
    samples = np.array(first.sample)
    truth = np.array(first.truth)[:, :9]
    use = valid_lines & motion.evaluate[samples]
    if motion.test_wrist[samples].max(initial=-1) >= 0:
        wrist = motion.test_wrist[samples]
        target = motion.target[samples]
        use &= wrist >= 0
    else:  # real motion: both wrists against the truth
        wrist = np.full(samples.size, -1)
        target = np.full((samples.size, 3), np.nan)
    estimates = [
        (f"{lifting}:{key}", est) for lifting, out in per_line.items() for key, est in out.items()
    ]
    if ablation:
        for label, (params, lifting) in ablations().items():
            estimates.append((f"ablation:{label}", _fused_joints(runs[lifting], cams, params)))
    for name, est in estimates:
        key = name.split(":", 1)[1]
        if np.any(wrist[use] >= 0):
            idx = np.flatnonzero(use)
            e = np.linalg.norm(est[idx, wrist[idx]] - target[idx], axis=1)
        else:
            e = np.linalg.norm(
                est[use][:, [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]]
                - truth[use][:, [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]],
                axis=2,
            ).mean(axis=1)
        e = e[np.isfinite(e)]  # an ablation variant may not be valid everywhere
        methods[name] = e.tolist()
        je = np.linalg.norm(est[use] - truth[use], axis=2).mean(axis=1)
        joints_err[name] = je[np.isfinite(je)].tolist()
        if key in (*[c.name for c in cams], "fused"):
            series[name] = e.tolist()
    position = motion.position[samples][use].tolist() if np.any(wrist >= 0) else []
    coverage = (
        float(valid_lines[motion.evaluate[samples]].mean())
        if motion.evaluate[samples].any()
        else 0.0
    )
    return {
        "wrist": methods,
        "joints": joints_err,
        "position": position,
        "series": series,
        "fused_valid_fraction": coverage,
        "motion": _motion_samples(first, truth, valid_lines, per_line, cams),
    }


def _motion_samples(
    run: SimRun,
    truth: F64,
    valid: NDArray[np.bool_],
    per_line: dict[str, dict[str, F64]],
    cams: list[CameraModel],
) -> dict[str, Any]:
    """Per observation from the first fused frame on: each wrist's and elbow's true speed
    and every method's error (NaN where it had no joint), and each method's wrist lag."""
    times = np.array([o.t for o in run.observations])
    speed = speed_bands.true_speed(times, [o.camera for o in run.observations], truth)
    start = int(np.argmax(valid)) if valid.any() else times.size
    counts = np.arange(times.size) >= start
    methods = [(lf, k) for lf in per_line for k in [*(c.name for c in cams), "fused"]]
    out: dict[str, Any] = {"lag_ms": {}}
    for part, joints in MOTION_JOINTS.items():
        sp = speed[:, joints]
        keep = counts[:, None] & np.isfinite(sp)
        entry: dict[str, list[float]] = {"speed": sp[keep].tolist()}
        for lf, key in methods:
            est = per_line[lf][key][:, joints]
            entry[f"{lf}:{key}"] = np.linalg.norm(est - truth[:, joints], axis=2)[keep].tolist()
        out[part] = entry
    for lf, key in methods:
        lags = [
            speed_bands.lag_s(
                times[counts],
                per_line[lf][key][counts, j],
                truth[counts, j],
                speed[counts, j] >= 0.5,
            )
            for j in MOTION_JOINTS["wrist"]
        ]
        finite = [x for x in lags if np.isfinite(x)]
        out["lag_ms"][f"{lf}:{key}"] = [1000.0 * float(np.mean(finite))] if finite else []
    return out


def run_job(job: Job, seed: int, cameras: int, ablation: bool = False) -> dict[str, Any]:
    """Simulate one job for every tracker mode and score it (runs in a worker process)."""
    from skelfuse.sim.cell import default_cameras

    cell = SimCell(cameras=tuple(default_cameras(cameras)))
    cams = [CameraModel(c.name, c.to_world) for c in cell.cameras]
    motion = _motion(job, seed)
    runs = simulate(motion, cell, seed=seed)
    result: dict[str, Any] = {"job": job.label, "task": job.task, "seconds": motion.duration}
    for tracker in TRACKERS:
        pair = {lf: runs[(tracker, lf)] for lf in ("paper", "improved")}
        result[tracker] = evaluate(motion, pair, cams, ablation)
    return result


def _merge(results: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """task -> tracker -> concatenated error lists."""
    merged: dict[str, dict[str, dict[str, Any]]] = {}
    for r in results:
        task = r["task"] if r["task"] != "bvh" else "real motion"
        for tracker in TRACKERS:
            dst = merged.setdefault(task, {}).setdefault(
                tracker, {"wrist": {}, "joints": {}, "position": [], "series": {}}
            )
            src = r[tracker]
            for part in ("wrist", "joints", "series"):
                for k, v in src[part].items():
                    dst[part].setdefault(k, []).extend(v)
            dst["position"].extend(src["position"])
            motion = dst.setdefault("motion", {})
            for part, entry in src["motion"].items():
                for k, v in entry.items():
                    motion.setdefault(part, {}).setdefault(k, []).extend(v)
    return merged


def _stats(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values) * 100.0
    return (float(a.mean()), float(a.std())) if a.size else (float("nan"), float("nan"))


SPIKE_M = 0.30
"""A fused wrist error over this is a spike (issue "fast motion": none for more than two
frames in a row in any scripted task)."""


def spikes(errors: list[float]) -> dict[str, float | int]:
    """p99 and maximum (cm) of per-sample errors in order, the samples over ``SPIKE_M`` and
    the longest run of them."""
    e = np.asarray(errors)
    over = e > SPIKE_M
    longest = run = 0
    for x in over.tolist():
        run = run + 1 if x else 0
        longest = max(longest, run)
    return {
        "p99_cm": float(np.percentile(e, 99) * 100.0) if e.size else float("nan"),
        "max_cm": float(e.max() * 100.0) if e.size else float("nan"),
        "over_30cm": int(over.sum()),
        "longest_run_over_30cm": longest,
    }


def summarise(merged: dict[str, dict[str, dict[str, Any]]], cameras: list[str]) -> dict[str, Any]:
    """Mean/std per method, best camera with hindsight, and the pass/fail of the claims."""
    summary: dict[str, Any] = {}
    for task, per_tracker in merged.items():
        for tracker, data in per_tracker.items():
            rows: dict[str, Any] = {}
            for lifting in ("paper", "improved"):
                cams = {c: _stats(data["wrist"][f"{lifting}:{c}"]) for c in cameras}
                best = min(cams, key=lambda c: cams[c][0])
                rows[lifting] = {
                    "cameras": {c: list(v) for c, v in cams.items()},
                    "best_camera": best,
                    "best_single": list(cams[best]),
                    "mean_baseline": list(_stats(data["wrist"][f"{lifting}:mean"])),
                    "fused": list(_stats(data["wrist"][f"{lifting}:fused"])),
                    "fused_all_joints": list(_stats(data["joints"][f"{lifting}:fused"])),
                    "best_single_all_joints": list(_stats(data["joints"][f"{lifting}:{best}"])),
                    "n": len(data["wrist"][f"{lifting}:fused"]),
                }
            imp = rows["improved"]["fused"]
            baselines = [
                rows[lf][k]
                for lf in ("paper", "improved")
                for k in ("best_single", "mean_baseline")
            ]
            rows["improved_beats_baselines"] = bool(
                all(imp[0] < b[0] and imp[1] < b[1] for b in baselines)
            )
            rows["improved_no_worse_than_paper"] = bool(imp[0] <= rows["paper"]["fused"][0])
            rows["spikes"] = {
                lf: spikes(data["series"].get(f"{lf}:fused", [])) for lf in ("paper", "improved")
            }
            if data["position"]:
                pos = np.array(data["position"])
                per_pos = {}
                for p in sorted(set(pos.tolist()) - {0}):
                    sel = pos == p
                    per_pos[str(p)] = {
                        k: list(_stats(list(np.asarray(data["wrist"][k])[sel])))
                        for k in [*(f"paper:{c}" for c in cameras), "paper:fused", "improved:fused"]
                    }
                rows["per_position"] = per_pos
            summary.setdefault(task, {})[tracker] = rows
            abl = {
                k.split(":", 1)[1]: {"wrist": list(_stats(v)), "n": len(v)}
                for k, v in data["wrist"].items()
                if k.startswith("ablation:")
            }
            if abl:
                summary.setdefault("ablation", {}).setdefault(task, {})[tracker] = abl
    return summary


def summarise_speed(
    merged: dict[str, dict[str, dict[str, Any]]], cameras: list[str]
) -> dict[str, Any]:
    """task -> tracker -> wrist and elbow error by true speed band for each camera alone and
    both fused modes, the better camera per band and the fused/better ratio, the wrist lag of
    each method, and the task's distribution of wrist speeds."""
    out: dict[str, Any] = {}
    for task, per_tracker in merged.items():
        for tracker, data in per_tracker.items():
            motion = data["motion"]
            rows: dict[str, Any] = {}
            for part in MOTION_JOINTS:
                entry = motion[part]
                sp = np.asarray(entry["speed"])
                counts = np.ones(sp.size, dtype=bool)
                bands = {
                    k: speed_bands.by_band(np.asarray(v), sp, counts)
                    for k, v in entry.items()
                    if k != "speed"
                }
                for lf in ("paper", "improved"):
                    for label, fused in bands[f"{lf}:fused"].items():
                        cams = {c: bands[f"{lf}:{c}"][label]["error_cm"] for c in cameras}
                        known = {c: v for c, v in cams.items() if np.isfinite(v)}
                        better = min(known, key=lambda c: known[c]) if known else None
                        fused[f"better_camera_{lf}"] = better
                        b = known[better] if better is not None else float("nan")
                        fused["ratio_to_better_camera"] = float(fused["error_cm"]) / b
                rows[part] = bands
                if part == "wrist":
                    rows["distribution"] = speed_bands.distribution(sp, counts)
            rows["lag_ms"] = {
                k: float(np.mean(v)) if v else float("nan") for k, v in motion["lag_ms"].items()
            }
            out.setdefault(task, {})[tracker] = rows
    return out


def format_speed(speed: dict[str, Any], cameras: list[str]) -> str:
    """Wrist error (cm) by true speed band, improved lifting's cameras against fused."""
    out = []
    for task, per_tracker in speed.items():
        headers = [
            "tracker",
            "wrist speed",
            "share",
            "n",
            *[f"{c} (impr.)" for c in cameras],
            "fused paper",
            "fused improved",
            "ratio",
            "coverage fused/cams",
        ]
        rows = []
        for tracker, r in per_tracker.items():
            w = r["wrist"]
            for label, fused in w["improved:fused"].items():
                cams = [w[f"improved:{c}"][label] for c in cameras]
                cov = min(float(c["coverage"]) for c in cams)
                rows.append(
                    [
                        tracker,
                        label,
                        f"{100.0 * r['distribution'][label]:.1f} %",
                        fused["n"],
                        *[f"{c['error_cm']:.1f}" for c in cams],
                        f"{w['paper:fused'][label]['error_cm']:.1f}",
                        f"{fused['error_cm']:.1f}",
                        f"{fused['ratio_to_better_camera']:.2f}",
                        f"{float(fused['coverage']):.2f} / {cov:.2f}",
                    ]
                )
        lags = [
            f"{tracker}: paper {r['lag_ms']['paper:fused']:.0f}, improved "
            f"{r['lag_ms']['improved:fused']:.0f}, cameras "
            + "/".join(f"{r['lag_ms'][f'improved:{c}']:.0f}" for c in cameras)
            for tracker, r in per_tracker.items()
        ]
        out.append(
            f"\n{task}: wrist error by true wrist speed (cm; ratio = fused improved / better "
            "camera)\n"
            + table(headers, rows)
            + "\nwrist lag behind the truth (ms): "
            + "; ".join(lags)
        )
    return "\n".join(out)


def plot_speed(speed: dict[str, Any], cameras: list[str], path: Path) -> None:
    """Wrist error by true speed band, one panel per task and tracker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks_ = list(speed)
    trackers = list(next(iter(speed.values())))
    fig, axes = plt.subplots(
        len(tasks_),
        len(trackers),
        figsize=(3.2 * len(trackers), 2.6 * len(tasks_)),
        squeeze=False,
        sharey=True,
    )
    for row, task in enumerate(tasks_):
        for col, tracker in enumerate(trackers):
            ax = axes[row, col]
            w = speed[task][tracker]["wrist"]
            labels = list(w["improved:fused"])
            x = np.arange(len(labels))
            for c in cameras:
                ax.plot(
                    x,
                    [w[f"improved:{c}"][b]["error_cm"] for b in labels],
                    "o--",
                    lw=0.8,
                    label=f"{c} camera",
                )
            ax.plot(x, [w["paper:fused"][b]["error_cm"] for b in labels], "s-", label="fused paper")
            ax.plot(
                x,
                [w["improved:fused"][b]["error_cm"] for b in labels],
                "D-",
                lw=1.6,
                label="fused improved",
            )
            ax.set_xticks(x, [b.replace(" m/s", "") for b in labels], fontsize=7)
            ax.set_title(f"{task}, {tracker}", fontsize=8)
            if col == 0:
                ax.set_ylabel("wrist error (cm)")
            if row == len(tasks_) - 1:
                ax.set_xlabel("true wrist speed (m/s)", fontsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def format_tables(summary: dict[str, Any], cameras: list[str]) -> str:
    """Tables shaped like the paper's Tables 3-5 (mean / std of wrist error, cm)."""
    out = []
    for task, per_tracker in summary.items():
        if task == "ablation":
            out.append(format_ablation(per_tracker))
            continue
        headers = [
            "tracker",
            *[f"{c} (paper)" for c in cameras],
            "fused paper",
            *[f"{c} (impr.)" for c in cameras],
            "mean-of-cams",
            "best single",
            "fused improved",
            "all joints paper/impr.",
            "beats",
        ]
        rows = []
        for tracker, r in per_tracker.items():
            p, i = r["paper"], r["improved"]

            def f(v: list[float]) -> str:
                return f"{v[0]:.1f} / {v[1]:.1f}"

            rows.append(
                [
                    tracker,
                    *[f(p["cameras"][c]) for c in cameras],
                    f(p["fused"]),
                    *[f(i["cameras"][c]) for c in cameras],
                    f(i["mean_baseline"]),
                    f"{f(i['best_single'])} ({i['best_camera']})",
                    f(i["fused"]),
                    f"{p['fused_all_joints'][0]:.1f} / {i['fused_all_joints'][0]:.1f}",
                    "yes" if r["improved_beats_baselines"] else "NO",
                ]
            )
        out.append(f"\n{task}: wrist error, mean / std (cm)\n" + table(headers, rows))
        spike_rows = [
            [
                tracker,
                lf,
                f"{sp['p99_cm']:.1f}",
                f"{sp['max_cm']:.1f}",
                sp["over_30cm"],
                sp["longest_run_over_30cm"],
            ]
            for tracker, r in per_tracker.items()
            for lf, sp in r["spikes"].items()
        ]
        out.append(
            f"\n{task}: fused wrist error tail (cm; samples over 30 cm, longest run of them)\n"
            + table(["tracker", "fused", "p99", "max", "over 30 cm", "longest run"], spike_rows)
        )
        first = next(iter(per_tracker.values()))
        if first.get("per_position"):
            t = "mediapipe_3d" if "mediapipe_3d" in per_tracker else next(iter(per_tracker))
            pp = per_tracker[t]["per_position"]
            heads = ["position", *[f"{c}" for c in cameras], "fused paper", "fused improved"]
            prow = []
            for pos, d in pp.items():
                cells = [f"paper:{c}" for c in cameras] + ["paper:fused", "improved:fused"]
                prow.append([pos, *[f"{d[k][0]:.1f} / {d[k][1]:.1f}" for k in cells]])
            out.append(f"\n{task}, per position ({t}, cf. Table 4)\n" + table(heads, prow))
    return "\n".join(out)


def format_ablation(ablation: dict[str, dict[str, dict[str, Any]]]) -> str:
    """What each part of ``improved`` does: wrist error with that part taken out."""
    cols = [(task, tracker) for task, per in ablation.items() for tracker in per]
    labels = list(next(iter(next(iter(ablation.values())).values())))
    headers = ["variant", *[f"{task[:7]} {tracker}" for task, tracker in cols]]
    rows = []
    for label in labels:
        row = [label]
        for task, tracker in cols:
            r = ablation[task][tracker][label]
            row.append(
                "never valid" if r["n"] == 0 else f"{r['wrist'][0]:.1f} / {r['wrist'][1]:.1f}"
            )
        rows.append(row)
    return "\nablation: wrist error, mean / std (cm), improved with one part out\n" + table(
        headers, rows
    )


def plot(merged: dict[str, dict[str, dict[str, Any]]], cameras: list[str], path: Path) -> None:
    """Fig. 9: wrist error per sample of the static task, each camera against fused."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    task = "static" if "static" in merged else next(iter(merged))
    trackers = list(merged[task])
    fig, axes = plt.subplots(len(trackers), 1, figsize=(11, 3.0 * len(trackers)), squeeze=False)
    for ax, tracker in zip(axes[:, 0], trackers, strict=True):
        s = merged[task][tracker]["series"]
        for c, style in zip(cameras, ["--", "-", ":", "-."] * 2, strict=False):
            ax.plot(np.asarray(s[f"paper:{c}"]) * 100, style, lw=0.7, label=f"{c} camera")
        ax.plot(np.asarray(s["paper:fused"]) * 100, lw=0.8, label="fused paper")
        ax.plot(np.asarray(s["improved:fused"]) * 100, lw=0.9, label="fused improved")
        ax.set_title(f"{task} task, {tracker}")
        ax.set_ylabel("wrist error (cm)")
        ax.set_ylim(0, 60)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("sample")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(
    out_dir: Path,
    quick: bool = False,
    touches: int = 5,
    cycles: tuple[int, int] = (3, 2),
    mocap: Path | None = DEFAULT_MOCAP,
    seed: int = 0,
    cameras: int = 2,
    workers: int | None = None,
    ablation: bool = False,
) -> dict[str, Any]:
    """Run the benchmark, print the tables, write ``accuracy.json`` and ``accuracy.png``."""
    jobs = plan(quick, touches, cycles, mocap)
    if mocap is not None and not mocap.is_dir():
        print(f"note: no mocap folder at {mocap}; real-motion clips skipped")
    progress = Progress("accuracy", len(jobs))
    n_workers = workers or min(len(jobs), os.cpu_count() or 1)
    results = []
    if n_workers <= 1:
        for job in jobs:
            results.append(run_job(job, seed, cameras, ablation))
            progress.step(job.label)
    else:
        with ProcessPoolExecutor(n_workers) as pool:
            futures = {pool.submit(run_job, job, seed, cameras, ablation): job for job in jobs}
            for fut in futures:
                results.append(fut.result())
                progress.step(futures[fut].label)
    from skelfuse.sim.cell import default_cameras

    names = [c.name for c in default_cameras(cameras)]
    merged = _merge(results)
    summary = summarise(merged, names)
    speed = summarise_speed(merged, names)
    print(format_tables(summary, names))
    print(format_speed(speed, names))
    data = {
        "settings": {
            "quick": quick,
            "touches_per_wrist": touches,
            "cycles": list(cycles),
            "seed": seed,
            "cameras": names,
            "jobs": [j.label for j in jobs],
        },
        "summary": summary,
        "speed": speed,
    }
    write_json(out_dir / "accuracy.json", data)
    plot(merged, names, out_dir / "accuracy.png")
    plot_speed(speed, names, out_dir / "accuracy_speed.png")
    print(
        f"\nwrote {out_dir / 'accuracy.json'}, {out_dir / 'accuracy.png'} and "
        f"{out_dir / 'accuracy_speed.png'}"
    )
    return data

"""``skelfuse bench people``: several people in the simulated cell (issue "several people").

Each scene is the worker at the table (the dynamic task) and ``people - 1`` passers-by
walking across behind them and back (:func:`skelfuse.sim.tasks.passer_by`), neighbours
0.6 m apart walking opposite ways, so they pass and hide each other (and the worker) from
the cameras in the ray cast; 2 or 4 cameras. The people-form observations go through the
daemon's :class:`~skelfuse.fusion.crowd.CrowdFuser`; after every observation the
confirmed, valid fused people are matched to the people in view (a camera listed them in
the last 0.1 s with at least 8 of their 11 joints: a person at the edge of every view,
a few joints seen, is not counted as in view) by assignment on the pelvis (gated at
0.5 m), and scored:

- **wrist error** per person (vouched wrists of the matched fused person), against the
  better single camera's own view of that person at the same times (the camera's people
  matched to the truth by hindsight: the simulator's tracker id; every wrist it reports)
  and against the single-person figure of the same task: that person alone in the cell
  (the worker at the table, or the passer-by on their walk with the robot moving as in
  the scenes), single-form lines through the single-person fuser;
- **id switches** (a person's matched id changes to one another person had, or while
  their old track is still followed), **new ids** (a person matched again under a new id
  after their old track was lost: no re-identification), **fragmentations** (a person in
  view unmatched, then matched again), **duplicates** (a confirmed fused person with nobody
  within 0.5 m for more than 0.2 s), **missed** (share of in-view time unmatched),
  **coverage** (share of in-view time after a person's first 2 s matched with both wrists
  vouched); what of it the cameras allowed: **wrists observable** (share of that time in
  which every link of each wrist's chain from the pelvis had been seen by some camera
  sure of both its joints within ``[fusion] max_extrapolation_s``: a link unmeasured
  longer bounds the joints beyond it, and no fusion may vouch for them) and **coverage
  while observable** (the coverage of that part of the time only);
- the **cost** of one observation (association and every person's fuser) against
  people x cameras: the median of :data:`COST_REPEATS` timings of the scene's fusion,
  each beside one of the worker alone through the single-person fuser.

Writes ``people.json`` and ``people.png`` (each scene's people over time, coloured by
fused id, the truth in grey).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from skelfuse.bench._report import Progress, in_processes, table, write_json
from skelfuse.fusion.crowd import CrowdFuser, FusedPerson
from skelfuse.fusion.fuser import CameraModel, Fuser, view_sure
from skelfuse.fusion.kinematics import ON_PATH
from skelfuse.fusion.params import IMPROVED
from skelfuse.sim.cell import SimCell, SimRun, default_cameras, simulate
from skelfuse.sim.tasks import RATE_HZ, Motion, dynamic_task, passer_by
from skelfuse.skeleton import LINK_DISTAL, LINK_PROXIMAL, N_LINKS, Joint

F64 = NDArray[np.float64]
WRISTS = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
MATCH_M = 0.5
"""A fused person counts as a true one within this pelvis distance."""
DUPLICATE_S = 0.2
SETTLE_S = 2.0
"""Coverage counts from a person's first 2 s in view on."""
IN_VIEW_S = 0.1
IN_VIEW_JOINTS = 8
"""A camera's view of a person counts as seeing them with at least this many joints."""
_WRIST_PATHS = ON_PATH[WRISTS]
"""``(2, L)``: the links on each wrist's chain from the pelvis."""


@dataclass(frozen=True, slots=True)
class Scene:
    people: int
    cameras: int

    @property
    def name(self) -> str:
        return f"{self.people} people x {self.cameras} cameras"


@dataclass(frozen=True, slots=True)
class Solo:
    """Passer-by ``person`` of the scenes alone in the cell: the single-person figure of
    their task (the walk, the robot moving as in the scenes, so it hides them alike)."""

    person: int
    cameras: int

    @property
    def name(self) -> str:
        return f"passer-by {self.person} x {self.cameras} cameras"


SCENES = (Scene(2, 2), Scene(3, 2), Scene(4, 2), Scene(2, 4), Scene(4, 4))
ALONE = (Scene(1, 2), Scene(1, 4))
"""The worker alone: the single-person figure and the cost baseline."""


def _solos(scenes: tuple[Scene, ...]) -> list[Solo]:
    """Every passer-by of ``scenes`` alone, once per camera layout."""
    pairs = {(k, s.cameras) for s in scenes for k in range(1, s.people)}
    return [Solo(k, c) for c, k in sorted((c, k) for k, c in pairs)]


def _run(scene: Scene | Solo, seconds: float, seed: int) -> SimRun:
    worker: Motion = dynamic_task(1, 1, seed=seed)
    n = min(worker.times.size, int(seconds * RATE_HZ))
    worker = worker.window(0, n)
    if isinstance(scene, Solo):
        main = replace(passer_by(scene.person, n, seed), robot_joints=worker.robot_joints)
        others: list[Motion] = []
    else:
        main, others = worker, [passer_by(k, n, seed) for k in range(1, scene.people)]
    cell = SimCell(cameras=tuple(default_cameras(scene.cameras)))
    runs = simulate(main, cell, ["mediapipe_2d"], ["improved"], seed=seed, others=others)
    return runs[("mediapipe_2d", "improved")]


def _models(scene: Scene | Solo) -> list[CameraModel]:
    return [CameraModel(c.name, c.to_world) for c in default_cameras(scene.cameras)]


def _alone(scene: Scene | Solo, run: SimRun) -> dict[str, Any]:
    """One person alone through the single-person fuser: wrist error, cost and coverage
    (share of the frames after the first 2 s with both wrists vouched for)."""
    fuser = Fuser(_models(scene), IMPROVED)
    start = time.perf_counter()
    frames = [fuser.push(obs) for obs in run.observations]
    cost = (time.perf_counter() - start) / max(len(run.observations), 1)
    errors: list[float] = []
    settled = covered = 0
    t0 = run.observations[0].t if run.observations else 0.0
    for obs, frame, truth in zip(run.observations, frames, run.truth, strict=True):
        ok = frame.vouched()[WRISTS]
        if frame.valid:
            errors += np.linalg.norm(frame.joints[WRISTS] - truth[WRISTS], axis=1)[ok].tolist()
        late = obs.t - t0 >= SETTLE_S
        settled += late
        covered += bool(late and ok.all())
    return {
        "wrist_error_cm": _cm(errors),
        "cost_ms": cost * 1e3,
        "coverage": _share(covered, settled),
    }


COST_REPEATS = 5
"""Timings of each scene's fusion, alternating with the worker alone's (the median ratio
is the figure: one timing swings by a fifth on a busy machine)."""


def _cost(scene: Scene, run: SimRun, alone: SimRun, repeats: int) -> tuple[float, float]:
    """(median ms per observation of the scene's people-form fusion, median ratio to the
    single-person fuser's on the worker alone), timed ``repeats`` times in turn."""
    models = _models(scene)
    crowd_ms, ratios = [], []
    for _ in range(repeats):
        crowd = CrowdFuser(models, IMPROVED)
        start = time.perf_counter()
        for obs in run.observations:
            crowd.push(obs)
        c = (time.perf_counter() - start) / max(len(run.observations), 1)
        fuser = Fuser(models, IMPROVED)
        start = time.perf_counter()
        for obs in alone.observations:
            fuser.push(obs)
        a = (time.perf_counter() - start) / max(len(alone.observations), 1)
        crowd_ms.append(c * 1e3)
        ratios.append(c / a)
    return float(np.median(crowd_ms)), float(np.median(ratios))


def _cm(errors: list[float]) -> float | None:
    return round(100.0 * float(np.mean(errors)), 2) if errors else None


def _score(scene: Scene, run: SimRun) -> tuple[dict[str, Any], dict[str, Any]]:
    """Fuse one scene; the figures, and the traces the plot draws."""
    models = _models(scene)
    to_world = {m.name: m.to_world for m in models}
    crowd = CrowdFuser(models, IMPROVED)
    n = scene.people
    seen_at = np.full(n, -math.inf)
    first_seen = np.full(n, math.nan)
    fused_err: list[list[float]] = [[] for _ in range(n)]
    camera_err: dict[str, list[list[float]]] = {m.name: [[] for _ in range(n)] for m in models}
    last_id: list[int | None] = [None] * n
    gap = [False] * n
    switches = fragments = renewed = 0
    owner: dict[int, int] = {}
    """Fused id -> the true person it was first matched to."""
    in_view = matched = 0
    # per person: settled in-view samples, those covered, observable, covered while so
    settled, covered, observable, covered_observable = (np.zeros(n, dtype=int) for _ in range(4))
    link_seen_at = np.full((n, N_LINKS), -math.inf)
    horizon = IMPROVED.max_extrapolation_s
    lonely: dict[int, float] = {}
    duplicates: set[int] = set()
    trace: dict[int, list[tuple[float, float]]] = {}
    truth_trace: list[tuple[float, list[float]]] = []
    for obs, truths in zip(run.observations, run.people_truth, strict=True):
        persons = crowd.push(obs)
        t = obs.t
        R, p = to_world[obs.camera][:3, :3], to_world[obs.camera][:3, 3]
        camera_wrists: dict[int, F64] = {}
        for view in obs.people or ():
            k = int(view.track or 0)
            if int(np.isfinite(view.joints[:, 0]).sum()) >= IN_VIEW_JOINTS:
                seen_at[k] = t
            if math.isnan(first_seen[k]):
                first_seen[k] = t
            camera_wrists[k] = view.joints[WRISTS] @ R.T + p
            sure = view_sure(view.joints, view.confidence, IMPROVED)  # hidden: listed, unsure
            link_seen_at[k, sure[LINK_PROXIMAL] & sure[LINK_DISTAL]] = t
        visible = [k for k in range(n) if t - seen_at[k] <= IN_VIEW_S]
        fused = [q for q in persons if q.state == "confirmed" and q.frame.valid]
        cost = np.full((len(visible), len(fused)), 1e6)
        for a, k in enumerate(visible):
            for b, q in enumerate(fused):
                d = float(np.linalg.norm(q.frame.joints[Joint.PELVIS] - truths[k][Joint.PELVIS]))
                if d <= MATCH_M:
                    cost[a, b] = d
        pairs: dict[int, FusedPerson] = {}
        if visible and fused:
            rows, cols = linear_sum_assignment(cost)
            pairs = {
                visible[r]: fused[c] for r, c in zip(rows, cols, strict=True) if cost[r, c] < 1e6
            }
        for k in visible:
            in_view += 1
            match = pairs.get(k)
            late = t - first_seen[k] >= SETTLE_S
            settled[k] += late
            measurable = t - link_seen_at[k] <= horizon
            seen = late and bool((measurable | ~_WRIST_PATHS).all())
            observable[k] += seen
            if match is None:
                gap[k] = last_id[k] is not None
                continue
            matched += 1
            if k in camera_wrists:  # the camera's own view, at the times the person is fused
                e = np.linalg.norm(camera_wrists[k] - truths[k][WRISTS], axis=1)
                camera_err[obs.camera][k] += e[np.isfinite(e)].tolist()
            before = last_id[k]
            if before is not None and match.id != before:
                alive = crowd.tracker.tracks.get(before)
                taken = owner.get(match.id, k) != k
                if taken or (alive is not None and alive.state != "lost"):
                    switches += 1
                else:
                    renewed += 1
            if gap[k]:
                fragments += 1
            owner.setdefault(match.id, k)
            last_id[k], gap[k] = match.id, False
            ok = match.frame.vouched()[WRISTS]
            err = np.linalg.norm(match.frame.joints[WRISTS] - truths[k][WRISTS], axis=1)
            fused_err[k] += err[ok].tolist()
            covered[k] += bool(late and ok.all())
            covered_observable[k] += bool(seen and ok.all())
        near_truth = {q.id for q in pairs.values()}
        for q in fused:
            pelvis = q.frame.joints[Joint.PELVIS]
            alone = all(np.linalg.norm(pelvis - tr[Joint.PELVIS]) > MATCH_M for tr in truths)
            if q.id in near_truth or not alone:
                lonely.pop(q.id, None)
            elif t - lonely.setdefault(q.id, t) > DUPLICATE_S:
                duplicates.add(q.id)
            trace.setdefault(q.id, []).append((t, float(pelvis[0])))
        truth_trace.append((t, [float(tr[Joint.PELVIS][0]) for tr in truths]))
    per_person = []
    for k in range(n):
        cams = [v for e in camera_err.values() if (v := _cm(e[k])) is not None]
        best = min(cams, default=None)
        mine = _cm(fused_err[k])
        per_person.append(
            {
                "person": k,
                "wrist_error_cm": mine,
                "better_single_camera_cm": best,
                "below_better_camera": None if best is None or mine is None else mine < best,
                "coverage": _share(covered[k], settled[k]),
                "wrists_observable": _share(observable[k], settled[k]),
                "coverage_while_observable": _share(covered_observable[k], observable[k]),
            }
        )
    figures = {
        "observations": len(run.observations),
        "ids_used": crowd.tracker.ids_used,
        "id_switches": switches,
        "new_ids": renewed,
        "fragmentations": fragments,
        "duplicates": len(duplicates),
        "missed_share": round(1.0 - matched / in_view, 4) if in_view else None,
        "coverage": _share(covered.sum(), settled.sum()),
        "wrists_observable": _share(observable.sum(), settled.sum()),
        "coverage_while_observable": _share(covered_observable.sum(), observable.sum()),
        "per_person": per_person,
    }
    return figures, {"fused": trace, "truth": truth_trace}


def _share(part: int | np.integer[Any], whole: int | np.integer[Any]) -> float | None:
    return round(int(part) / int(whole), 4) if whole else None


def run(out: Path, quick: bool = False, seed: int = 0, jobs: int = 1) -> dict[str, Any]:
    """Every scene; writes ``people.json`` and ``people.png`` under ``out``. The scenes
    are simulated in ``jobs`` processes first (the figures do not depend on it); the
    fusion and its cost are then measured here, one scene at a time, nothing beside."""
    seconds = 8.0 if quick else 30.0
    scenes = SCENES[:2] + SCENES[-1:] if quick else SCENES
    solos = _solos(scenes)
    every: list[Scene | Solo] = [*ALONE, *solos, *scenes]
    progress = Progress("people", 2 * len(every))
    sims = in_processes(
        _run,
        jobs,
        every,
        [seconds] * len(every),
        [seed] * len(every),
        done=lambda k, _: progress.step(f"{every[k].name} simulated"),
    )
    alone: dict[int, dict[str, Any]] = {}
    alone_runs: dict[int, SimRun] = {}
    for scene, sim in zip(ALONE, sims[: len(ALONE)], strict=True):
        alone_runs[scene.cameras] = sim
        alone[scene.cameras] = _alone(scene, sim)
        progress.step(f"{scene.name} (the worker alone)")
    passers: dict[tuple[int, int], dict[str, Any]] = {}
    for solo, sim in zip(solos, sims[len(ALONE) : len(ALONE) + len(solos)], strict=True):
        passers[(solo.person, solo.cameras)] = _alone(solo, sim)
        progress.step(f"{solo.name} (alone)")
    results: dict[str, Any] = {}
    traces: dict[str, Any] = {}
    for scene, sim in zip(scenes, sims[len(ALONE) + len(solos) :], strict=True):
        figures, traces[scene.name] = _score(scene, sim)
        cost_ms, ratio = _cost(scene, sim, alone_runs[scene.cameras], 1 if quick else COST_REPEATS)
        figures["cost_ms"] = round(cost_ms, 4)
        figures["cost_vs_alone"] = round(ratio, 2)
        for k, person in enumerate(figures["per_person"]):
            own = alone[scene.cameras] if k == 0 else passers[(k, scene.cameras)]
            mine, theirs = person["wrist_error_cm"], own["wrist_error_cm"]
            person["alone_wrist_error_cm"] = theirs
            person["vs_alone"] = round(mine / theirs, 3) if mine is not None and theirs else None
        figures["worker_vs_alone"] = figures["per_person"][0]["vs_alone"]  # the figure of old
        results[scene.name] = figures
        progress.step(
            f"{scene.name}: switches {figures['id_switches']}, duplicates "
            f"{figures['duplicates']}, coverage {figures['coverage']}"
        )
    data = {
        "seed": seed,
        "seconds": seconds,
        "quick": quick,
        "alone": {f"1 person x {c} cameras": v for c, v in alone.items()},
        "passers_alone": {Solo(k, c).name: v for (k, c), v in passers.items()},
        "scenes": results,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "people.json", data)
    _plot(out / "people.png", traces)
    rows = [
        [
            name,
            r["id_switches"],
            r["new_ids"],
            r["fragmentations"],
            r["duplicates"],
            r["missed_share"],
            r["coverage"],
            r["wrists_observable"],
            r["coverage_while_observable"],
            " / ".join(str(p["wrist_error_cm"]) for p in r["per_person"]),
            " / ".join(str(p["vs_alone"]) for p in r["per_person"]),
            r["cost_vs_alone"],
        ]
        for name, r in results.items()
    ]
    print(
        table(
            [
                "scene",
                "switches",
                "new ids",
                "fragments",
                "duplicates",
                "missed",
                "coverage",
                "observable",
                "cov. observable",
                "wrist err cm (per person)",
                "vs alone (per person)",
                "cost/alone",
            ],
            rows,
        )
    )
    print(f"wrote {out / 'people.json'} and {out / 'people.png'}")
    return data


def _plot(path: Path, traces: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(traces), 1, figsize=(9, 2.2 * len(traces)), squeeze=False)
    colours = plt.get_cmap("tab10")
    for ax, (name, tr) in zip(axes[:, 0], traces.items(), strict=True):
        if tr["truth"]:
            t = [x[0] for x in tr["truth"]]
            xs = np.array([x[1] for x in tr["truth"]])
            for k in range(xs.shape[1]):
                ax.plot(t, xs[:, k], color="0.75", lw=3, zorder=1)
        for k, points in sorted(tr["fused"].items()):
            ax.scatter(
                [x[0] for x in points],
                [x[1] for x in points],
                s=1.5,
                color=colours(k % 10),
                label=f"id {k}",
                zorder=2,
            )
        ax.set_title(name, fontsize=9)
        ax.set_ylabel("pelvis x (m)")
        ax.legend(fontsize=6, markerscale=4, loc="upper right", ncol=6)
    axes[-1, 0].set_xlabel("time (s); grey: the truth, dots: fused people by id")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

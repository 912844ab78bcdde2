"""The simulated cell: cameras around the robot, and the run that turns a motion into
observations per tracker mode and lifting, with ground truth for every observation."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from skelfuse import lifting
from skelfuse.geometry.transforms import look_at
from skelfuse.lifting import Intrinsics, LiftingParams
from skelfuse.observation import Observation, PersonView, people_observation
from skelfuse.sim import robot
from skelfuse.sim.body import PersonShape, capsules, joint_radius
from skelfuse.sim.raycast import DepthNoise, RayCastDepth
from skelfuse.sim.tasks import ROBOT_BASE, Motion
from skelfuse.sim.tracker import TRACKERS, TrackerModel, TrackerOutput, observe
from skelfuse.skeleton import N_JOINTS

F64 = NDArray[np.float64]

DEFAULT_INTRINSICS = Intrinsics(640, 480, 460.0, 460.0, 319.5, 239.5)
"""640 x 480 at about 70 degrees horizontal field of view (an OAK-D's colour camera)."""


@dataclass(frozen=True, slots=True)
class SimCamera:
    """One simulated depth camera."""

    name: str
    to_world: F64
    """``(4, 4)`` camera -> world."""
    intrinsics: Intrinsics = DEFAULT_INTRINSICS
    rate_hz: float = 30.0
    phase_s: float = 0.0
    """Offset of this camera's frame clock."""
    drop_fraction: float = 0.02
    """Frames lost on the way (USB, a busy host)."""


def default_cameras(count: int = 2) -> list[SimCamera]:
    """Cameras just left and right of the robot (Fig. 7), facing the person; more go on an
    arc around the cell (up to 8)."""
    target = np.array([0.0, 1.1, 1.15])
    spots = [
        (-0.55, -0.25, 1.55),
        (0.55, -0.25, 1.55),
        (-1.6, 1.0, 2.0),
        (1.6, 1.0, 2.0),
        (-1.2, 2.4, 1.9),
        (1.2, 2.4, 1.9),
        (0.0, -0.5, 2.2),
        (0.0, 2.9, 2.1),
    ]
    names = ["left", "right", "side_left", "side_right", "back_left", "back_right", "top", "back"]
    if not 1 <= count <= len(spots):
        raise ValueError(f"the simulated cell has 1 to {len(spots)} cameras, asked for {count}")
    return [
        SimCamera(names[i], look_at(np.array(spots[i]), target), phase_s=0.007 * i)
        for i in range(count)
    ]


@dataclass(frozen=True, slots=True)
class SimCell:
    """Everything the simulator needs besides the motion."""

    cameras: tuple[SimCamera, ...] = field(default_factory=lambda: tuple(default_cameras()))
    shape: PersonShape = field(default_factory=PersonShape)
    noise: DepthNoise = field(default_factory=DepthNoise)
    lifting: LiftingParams = field(default_factory=lambda: LiftingParams(patch_radius=2))
    wall_y_m: float = 3.2
    """A wall behind the person (the background that a joint "beside" the body reads)."""


LIFTINGS = ("paper", "improved")
"""``paper``: joints at the depth read (the near surface); ``improved``: moved back to the
limb's centre (:func:`skelfuse.lifting.surface_to_centre`) and, in model-3D mode, the hip
anchor moved back behind the belly."""
MODEL3D_HIP_OFFSET_M = 0.11


@dataclass(slots=True)
class SimRun:
    """Observations of one tracker mode and lifting, in arrival order, with truth."""

    tracker: str
    lifting: str
    observations: list[Observation] = field(default_factory=list)
    arrival: list[float] = field(default_factory=list)
    truth: list[F64] = field(default_factory=list)
    """Per observation: ``(J, 3)`` true joints, world frame, at its capture time."""
    sample: list[int] = field(default_factory=list)
    """Per observation: the motion sample nearest its capture time."""
    people_truth: list[tuple[F64, ...]] = field(default_factory=list)
    """Several people (``simulate(..., others=...)``): per observation, every person's
    true joints, person 0 (the worker) first; empty with one person."""

    def sort_by_arrival(self) -> None:
        order = np.argsort(self.arrival, kind="stable")
        self.observations = [self.observations[i] for i in order]
        self.truth = [self.truth[i] for i in order]
        self.sample = [self.sample[i] for i in order]
        self.arrival = [self.arrival[i] for i in order]
        if self.people_truth:
            self.people_truth = [self.people_truth[i] for i in order]


def scene(
    cell: SimCell, body: F64, robot_joints: F64, others: Sequence[F64] = ()
) -> tuple[tuple[F64, F64, F64], tuple[F64, F64]]:
    """Capsule arrays and background planes of the scene at one instant (``others``: the
    body points of more people, each occluding and occluded like the first)."""
    caps = capsules(body, cell.shape) + robot.capsules(robot_joints, ROBOT_BASE)
    for other in others:
        caps += capsules(other, cell.shape)
    a = np.array([c[0] for c in caps])
    b = np.array([c[1] for c in caps])
    r = np.array([c[2] for c in caps])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    offsets = np.array([0.0, cell.wall_y_m])
    return (a, b, r), (normals, offsets)


def simulate(
    motion: Motion,
    cell: SimCell,
    trackers: Sequence[str] = tuple(TRACKERS),
    liftings: Sequence[str] = LIFTINGS,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    others: Sequence[Motion] = (),
    stop: Callable[[], bool] | None = None,
) -> dict[tuple[str, str], SimRun]:
    """Run the cameras over a motion; one :class:`SimRun` per (tracker, lifting).

    All modes read one ray-cast depth view per camera frame, so they see the same depth.
    ``others``: more people (their body points; the robot follows ``motion``), which makes
    every observation a people-form one listing each person the camera finds (some joint
    seen), in an order shuffled per frame, with the person's number as the camera's
    tracker id; ``SimRun.people_truth`` then holds everyone's truth. ``stop``: asked before
    each camera frame; True ends the run there (what was simulated so far is returned).
    """
    models: list[TrackerModel] = [TRACKERS[t] for t in trackers]
    runs = {(m.name, lf): SimRun(m.name, lf) for m in models for lf in liftings}
    radius = joint_radius(cell.shape)
    frames: list[tuple[float, int, int]] = []
    for ci, cam in enumerate(cell.cameras):
        n = int((motion.duration - cam.phase_s) * cam.rate_hz)
        frames.extend((cam.phase_s + k / cam.rate_hz, ci, k) for k in range(n))
    frames.sort()
    drop_rng = np.random.default_rng([seed, 99])
    for done, (t, ci, k) in enumerate(frames):
        if stop is not None and stop():
            break
        if progress is not None and done % 500 == 0:
            progress(done / len(frames))
        cam = cell.cameras[ci]
        if drop_rng.random() < cam.drop_fraction:
            continue
        body, rj, sample = motion.at(t)
        bodies = [o.at(t)[0] for o in others]
        caps, planes = scene(cell, body, rj, bodies)
        view = RayCastDepth(
            cam.intrinsics,
            cam.to_world,
            caps,
            planes,
            cell.noise,
            (seed * 1_000_003 + ci) * 10_000_019 + k,
        )
        truth = body[:N_JOINTS].copy()
        truths = (truth, *(b[:N_JOINTS].copy() for b in bodies))
        for mi, model in enumerate(models):
            if k % model.frame_divisor:
                continue
            rng = np.random.default_rng([seed, mi, ci, k])

            out, step, lifted = _seen_as(model, truth, view, cam, cell, radius, rng)
            arrival = t + model.latency_s + float(rng.uniform(0.0, 0.01))
            seen = [(0, out, step, lifted)]
            for p, other in enumerate(truths[1:], start=1):
                rng_p = np.random.default_rng([seed, mi, ci, k, p])
                seen.append((p, *_seen_as(model, other, view, cam, cell, radius, rng_p)))
            if others:
                order = rng.permutation(len(seen))
                seen = [seen[i] for i in order]
            for lf in liftings:
                if others:
                    people = [
                        PersonView(joints[lf], o.confidence, s, track=p)
                        for p, o, s, joints in seen
                        if np.isfinite(joints[lf]).any()
                    ]
                    obs = people_observation(t, cam.name, people)
                else:
                    obs = Observation(t, cam.name, lifted[lf], step, out.confidence)
                run = runs[(model.name, lf)]
                run.observations.append(obs)
                run.arrival.append(arrival)
                run.truth.append(truth)
                run.sample.append(sample)
                if others:
                    run.people_truth.append(truths)
    for run in runs.values():
        run.sort_by_arrival()
    if progress is not None:
        progress(1.0)
    return runs


def _seen_as(
    model: TrackerModel,
    joints: F64,
    view: RayCastDepth,
    cam: SimCamera,
    cell: SimCell,
    radius: F64,
    rng: np.random.Generator,
) -> tuple[TrackerOutput, float | None, dict[str, F64]]:
    """One person's true joints through a tracker mode in one camera frame: the tracker's
    output, its depth step and its liftings."""
    out = observe(model, joints, cam.to_world, view, cam.intrinsics, radius, rng)
    step = lifting.depth_step_score(out.pixels, view, cam.intrinsics, cell.lifting)
    return out, step, _lift(model, out, view, cam, cell)


def _lift(
    model: TrackerModel, out: TrackerOutput, view: RayCastDepth, cam: SimCamera, cell: SimCell
) -> dict[str, F64]:
    """The tracker's output lifted to the camera frame, for each lifting."""
    none = np.full((N_JOINTS, 3), np.nan)
    if model.model3d:
        if out.landmarks is None or out.hip_mid_pixel is None:
            return {"paper": none, "improved": none}
        placed = lifting.place_model_landmarks(
            out.landmarks, out.hip_mid_pixel, view, cam.intrinsics, cell.lifting
        )
        # Moving the anchor back along its ray moves every landmark with it.
        anchor = out.hip_mid_pixel
        ray = cam.intrinsics.rays(anchor[:1], anchor[1:2])[0]
        back = MODEL3D_HIP_OFFSET_M * ray / np.linalg.norm(ray)
        anchored = lifting.anchor_model_landmarks(
            out.landmarks, out.pixels, out.confidence, view, cam.intrinsics, cell.lifting
        )
        return {"paper": placed, "improved": placed + back if anchored is None else anchored}
    joints = lifting.lift_keypoints(out.pixels, view, cam.intrinsics, cell.lifting)
    return {"paper": joints, "improved": lifting.surface_to_centre(joints)}

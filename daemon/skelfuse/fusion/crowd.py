"""Several people fused: people-form observations in, one fused skeleton per person out.

Each camera frame's people are carried into the world frame and matched to the person
tracks (:class:`~skelfuse.fusion.people.PeopleTracker`); each track then has a fuser of
its own (:class:`~skelfuse.fusion.fuser.Fuser`: length capture, filters and the per-link
choice, the paper's method per person), fed that camera's view of the person, or nothing
(all joints unseen) when the camera's frame did not show them, so that a camera's old
view of somebody who left it never counts as fresh.

A pure core like the fuser: no I/O and no clock but the observations' times.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from skelfuse.fusion.fuser import CameraModel, Fuser, given_joints, sure_joints
from skelfuse.fusion.params import FusionParams
from skelfuse.fusion.people import PeopleParams, PeopleTracker, SeenPerson, State
from skelfuse.observation import FusedFrame, Observation, PersonView, fused_to_dict
from skelfuse.skeleton import N_JOINTS, N_LINKS, derive_confidence, derive_joints

F64 = NDArray[np.float64]

FIRST_TRACK_ID = 1
"""Track ids start here: id 0 is the person of single-form observation lines."""

_UNSEEN = np.full((N_JOINTS, 3), np.nan)
_UNSEEN.setflags(write=False)


@dataclass(frozen=True, slots=True)
class FusedPerson:
    """One person as the fusion knows them at one instant."""

    id: int
    state: State
    frame: FusedFrame
    """The person's own fused skeleton (``valid`` False while their lengths are captured,
    and when nothing was seen of them for longer than the fusion may extrapolate)."""
    views: dict[str, F64]
    """Per camera that saw them within the staleness window, the world joints ``(J, 3)``
    it was sure of (NaN = not seen or not sure): what the judge places a person not fused
    yet by, and compares."""
    ambiguous: bool = False
    """Too close to another person to say who is who (assignment ambiguous lately, or a
    possible double of a person another camera sees)."""
    torso: F64 | None = None
    """``(K, 3)`` the association's torso of them (:data:`skelfuse.fusion.people.TORSO`
    joints; moved by views across each camera's ray and only slowly along it), or None."""

    @property
    def seen_by(self) -> tuple[str, ...]:
        """Cameras that saw the person within the staleness window."""
        return tuple(sorted(self.views))


class TrackFrame(NamedTuple):
    """One track's newest fused frame, as an observation leaves it."""

    id: int
    state: State
    frame: FusedFrame


class CrowdFuser:
    """The people-form fusion of one cell; one :meth:`push` per observation."""

    def __init__(
        self, cameras: Sequence[CameraModel], params: FusionParams, first_id: int = FIRST_TRACK_ID
    ) -> None:
        """``first_id``: the first track's id (a fusion restarted in a running daemon goes
        on from the old one's next, so that no id is used twice in a run)."""
        self.cameras = list(cameras)
        self.params = params
        self.tracker = PeopleTracker(
            PeopleParams(
                confirm_frames=max(1, params.confirm_frames),
                lost_timeout_s=params.lost_timeout_s,
                fresh_s=params.staleness_s,
                first_id=first_id,
                max_tracks=params.max_people + 1,
            )
        )
        self._index = {c.name: i for i, c in enumerate(cameras)}
        self._fusers: dict[int, Fuser] = {}
        self._frames: dict[int, FusedFrame] = {}
        self._views: dict[int, dict[str, tuple[float, F64]]] = {}
        """Per track, per camera: (time, world joints it was sure of) of its newest view."""
        self._counts: dict[str, tuple[float, int]] = {}
        """Per camera: (time, people) of its newest frame."""
        self._strays: dict[str, tuple[float, list[tuple[F64, int | None]]]] = {}
        """Per camera: the time of its newest frame and, of its people that no track
        follows there (no torso joint it is sure of), the world joints it was sure of (all
        NaN: none) and its tracker id."""
        self.t = -math.inf
        """Time of the newest observation pushed."""

    def push(self, obs: Observation) -> list[TrackFrame]:
        """Consume one people-form observation (a single-form one counts as one person);
        returns every track's newest frame, by id (what the judge needs of them besides:
        :meth:`persons`, built once per verdict, not per observation)."""
        i = self._index.get(obs.camera)
        if i is None:
            names = ", ".join(c.name for c in self.cameras)
            raise ValueError(f"unknown camera {obs.camera!r}; known: {names}")
        people = obs.people
        if people is None:
            people = (PersonView(obs.joints, obs.confidence, obs.depth_step),)
        to_world = self.cameras[i].to_world
        R, p = to_world[:3, :3], to_world[:3, 3]
        world = [derive_joints(person.joints @ R.T + p, copy=False) for person in people]
        conf = [
            None if person.confidence is None else derive_confidence(person.confidence)
            for person in people
        ]
        sure = [  # what association and the judge go by (a hidden joint: an occluder's depth)
            None if c is None else sure_joints(c, self.params, given_joints(person.joints))
            for c, person in zip(conf, people, strict=True)
        ]
        seen = [
            SeenPerson(w.copy() if s is None else np.where(s[:, None], w, np.nan), person.track)
            for w, s, person in zip(world, sure, people, strict=True)
        ]
        up = self.tracker.update(obs.t, {obs.camera: seen}, {obs.camera: p})
        self._counts[obs.camera] = (obs.t, len(people))
        followed = {r for _, r in up.matches}
        self._strays[obs.camera] = (
            obs.t,
            [
                (seen[r].joints, person.track)
                for r, person in enumerate(people)
                if r not in followed and np.isfinite(person.joints).any()
            ],
        )
        self.t = max(self.t, obs.t)
        by_track: dict[int, int] = {}  # track -> its person in this frame, to fuse
        absorbed: dict[int, int] = {}  # track -> its person here at another depth, to judge
        for key, k in up.matches.items():
            (absorbed if key in up.absorbed else by_track)[k] = key[1]
        for k in up.dropped:
            self._fusers.pop(k, None)
            self._frames.pop(k, None)
            self._views.pop(k, None)
        for k, track in self.tracker.tracks.items():
            if track.state == "lost":
                self.invalidate(k)
                continue
            fuser = self._fusers.get(k)
            if fuser is None:
                fuser = self._fusers[k] = Fuser(self.cameras, self.params)
            r = by_track.get(k)
            views = self._views.setdefault(k, {})
            if r is None:  # this frame of the camera did not show them (or at another depth)
                views.pop(obs.camera, None)
                if k in absorbed:
                    views[obs.camera] = (obs.t, seen[absorbed[k]].joints)
                view = Observation(obs.t, obs.camera, _UNSEEN, depth_valid=obs.depth_valid)
            else:
                views[obs.camera] = (obs.t, seen[r].joints)
                person = people[r]
                view = Observation(
                    obs.t,
                    obs.camera,
                    person.joints,
                    person.depth_step,
                    person.confidence,
                    obs.depth_valid,
                )
            before = self._frames.get(k)
            frame = self._frames[k] = (
                fuser.push(view) if r is None else fuser.push(view, world[r], conf[r], sure[r])
            )
            ticked = before is None or frame.joints is not before.joints
            if ticked and frame.valid and frame.t - frame.root_t <= self.params.staleness_s:
                self.tracker.follow(k, frame.t, frame.joints)
        frames = self._frames
        return [
            TrackFrame(k, track.state, frames[k])
            for k, track in sorted(self.tracker.tracks.items())
            if k in frames
        ]

    def invalidate(self, k: int) -> None:
        """Mark person ``k``'s newest frame invalid (the safety chain refused it, or the
        track is lost)."""
        frame = self._frames.get(k)
        if frame is not None and frame.valid:
            self._frames[k] = replace(frame, valid=False)

    def persons(self, now: float | None = None) -> tuple[FusedPerson, ...]:
        """Every track (lost ones until dropped), by id; ``now`` (default: the newest
        observation's time) sets which camera views are fresh."""
        p = self.params
        t = self.t if now is None else now
        doubles = {k for pair in self.tracker.suspects for k in pair}
        since = t - p.staleness_s
        out = []
        for k, track in sorted(self.tracker.tracks.items()):
            frame = self._frames.get(k)
            if frame is None:
                continue
            views = {n: v for n, (s, v) in self._views.get(k, {}).items() if s >= since}
            out.append(
                FusedPerson(
                    k,
                    track.state,
                    frame,
                    views if track.state != "lost" else {},
                    t - track.ambiguous_t <= p.staleness_s or k in doubles,
                    track.torso.copy(),
                )
            )
        return tuple(out)

    def strays(self, now: float | None = None) -> list[tuple[str, F64, int | None]]:
        """The people that fresh cameras (as of ``now``, default the newest observation's
        time) see and no track follows: a camera sure of none of their torso joints (an
        arm through a gap, a body behind the robot) cannot say who they are, yet they are
        there. (camera, world joints it is sure of, the id of the track whose person the
        camera's tracker id says they are, or None), by camera; one the camera is sure of
        nothing of and whose tracker id is a followed person's is left out (that person,
        hidden from this camera: their track is judged in their place)."""
        t = self.t if now is None else now
        host = {(c, h): k.id for k in self.tracker.active() for c, h in k.hints.items()}
        out = []
        for camera, (seen_t, people) in sorted(self._strays.items()):
            if not 0.0 <= t - seen_t < self.params.staleness_s:
                continue
            for joints, hint in people:
                k = host.get((camera, hint)) if hint is not None else None
                if np.isfinite(joints).any() or k is None:
                    out.append((camera, joints, k))
        return out

    def crowded(self, now: float, max_people: int) -> str | None:
        """Why there are more people in view than the fusion follows (None: not so): a
        fresh camera's frame listing more than ``max_people``, or more active tracks."""
        p = self.params
        over = [
            f"camera {c} sees {n}"
            for c, (t, n) in sorted(self._counts.items())
            if n > max_people and 0.0 <= now - t < p.staleness_s
        ]
        active = len(self.tracker.active())
        if active > max_people:
            over.append(f"{active} people followed")
        if not over:
            return None
        return f"more people in view than [fusion] max_people = {max_people} ({'; '.join(over)})"

    def doubled(self, now: float, hold_s: float) -> str | None:
        """Why the cell cannot be vouched for because two tracks that no camera sees
        together have stayed within ``duplicate_m`` for ``hold_s`` (a moved camera, or two
        people each hidden from the other's camera); None: not so."""
        tracks = self.tracker.tracks
        for (a, b), since in self.tracker.suspects.items():
            if now - since >= hold_s:
                cams_a = ", ".join(tracks[a].seen_by)
                cams_b = ", ".join(tracks[b].seen_by)
                return (
                    f"people {a} (seen by {cams_a}) and {b} (seen by {cams_b}) stay within "
                    f"{self.tracker.params.duplicate_m:.1f} m and no camera sees both: one "
                    "person seen twice (a camera moved?) or two each hidden from a camera"
                )
        return None


def persons_to_list(
    persons: Sequence[FusedPerson], done: tuple[FusedFrame, dict[str, Any]] | None = None
) -> list[dict[str, Any]]:
    """The ``persons`` array of the fused line and the skeleton message (docs/formats.md);
    ``done``: a frame already written (:func:`fused_to_dict`) and its body, not redone."""
    out = []
    for person in persons:
        if done is not None and person.frame is done[0]:
            body = done[1]
        else:
            body = fused_to_dict(person.frame)
        out.append(
            {
                "id": person.id,
                "state": person.state,
                "valid": body["valid"],
                "joints": body["joints"],
                "radius": body["radius"],
                "links": body["links"],
                "seen_by": list(person.seen_by),
            }
        )
    return out


def no_frame(t: float) -> FusedFrame:
    """A fused frame with nothing in it (before any observation, or nobody followed)."""
    return FusedFrame(
        t,
        False,
        np.full((N_JOINTS, 3), np.nan),
        np.full((N_LINKS, 4), np.nan),
        np.full(N_LINKS, np.nan),
        ("",) * N_LINKS,
        "",
    )

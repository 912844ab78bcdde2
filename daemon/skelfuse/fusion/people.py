"""Several people: each camera's people matched to person tracks (issue "several people").

A pure core, numbers in and numbers out, no clock but the frames' times: at each update
the people one or more cameras saw (world-frame joints) are matched to the tracks by a
gated cost on the torso joints (pelvis, hips, shoulders, shoulder midpoint) against each
track's constant-velocity prediction, one camera at a time, with
``scipy.optimize.linear_sum_assignment``. A camera's own tracker id (``track`` in the
people form) only breaks near-ties; it never overrides geometry.

- A person no track takes starts a *tentative* track; it is *confirmed* after
  ``confirm_frames`` updates that saw it, or at once when two cameras see it within
  ``fresh_s`` of each other.
- A track unseen for ``lost_timeout_s`` is *lost* (not matched again: whoever comes back
  gets a new id), and dropped ``lost_timeout_s`` later. Ids are never reused.
- A camera's person that fits two tracks within ``ambiguity_m`` of each other (but for
  one that another person of the frame fits better by more than that: theirs), or two of
  one camera's people that fit one track so, or another assignment of the camera's people
  within ``ambiguity_m`` of the best (:func:`assignment_doubt`), is ambiguous: the tracks
  involved are listed in the update's ``ambiguous`` (the safety chain treats the zones
  within reach of them as UNKNOWN); their matches stand, so nobody is dropped.
- A track that a camera saw a moment ago under its tracker id is that camera's person
  with the same id in this frame wherever along the camera's rays they lie (within the
  gate across them), when geometry gave the person to no track: one frame's torso read
  at an occluder's depth (a passer-by behind the robot arm) otherwise starts a track in
  the robot zone, and that track, gone a frame later, leaves the zone waiting for a
  person who never was (the lost-inside memory counts people). A tentative track only
  that camera has seen is placed anew at the newer view (its old place was that
  camera's word too); a confirmed one keeps its place (the view is theirs, to judge,
  and fed to nothing).
- A person and a track that share no torso joint (one camera sure of the hips only, the
  track known by its shoulders) cost their torsos' distance on the floor plan plus
  ``lean_m`` (an upright torso's joints lie about above one another; otherwise each such
  view starts a second track on one person), and a match so made is ambiguous.
- Two fresh tracks that no camera sees together, closer than ``duplicate_m``, may be one
  person seen twice (a camera that moved places its people beside everybody else's):
  listed in ``suspects`` with the time they were first so; the safety chain treats them as
  ambiguous, and every zone as UNKNOWN once that has lasted ``duplicate_s``.

Each track's own fuser is :class:`skelfuse.fusion.crowd.CrowdFuser`'s.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from skelfuse.skeleton import Joint

F64 = NDArray[np.float64]

TORSO = np.array(
    [
        Joint.PELVIS,
        Joint.LEFT_HIP,
        Joint.RIGHT_HIP,
        Joint.SHOULDER_MID,
        Joint.LEFT_SHOULDER,
        Joint.RIGHT_SHOULDER,
    ],
    dtype=np.intp,
)
"""The joints that say who is who: a torso moves slowly and is rarely hidden whole."""

State = Literal["tentative", "confirmed", "lost"]

_UNMATCHABLE = 1e6
"""Cost of a pair outside the gate (the assignment may still pick it; it is then refused)."""


@dataclass(frozen=True, slots=True)
class SeenPerson:
    """One person in one camera's frame: world-frame joints ``(J, 3)`` (NaN = not seen)
    and the camera's own tracker id, if it has one."""

    joints: F64
    hint: int | None = None


@dataclass(slots=True)
class Track:
    """One person followed over time."""

    id: int
    state: State
    torso: F64
    """``(K, 3)`` torso joints at the last match (NaN where none was ever seen)."""
    torso_t: float
    """The time ``torso`` is of."""
    velocity: F64
    """``(3,)`` m/s, the torso's smoothed velocity."""
    last_t: float
    """Time of the last update that saw the track."""
    hits: int = 0
    """Updates that saw it."""
    seen_by: tuple[str, ...] = ()
    """Cameras that saw it within ``fresh_s`` of its last update."""
    camera_t: dict[str, float] = field(default_factory=dict)
    """Per camera, when it last saw the track."""
    ambiguous_t: float = -math.inf
    """When an update last found its assignment ambiguous."""
    followed_t: float = -math.inf
    """When :meth:`PeopleTracker.follow` last gave the torso from the person's fused
    skeleton (while recent, one camera's view no longer moves it)."""
    lost_t: float = math.nan
    """When it was declared lost."""
    hints: dict[str, int] = field(default_factory=dict)
    """Per camera, the tracker id that camera last gave this person."""

    def predicted(self, t: float, max_speed_m_s: float, horizon_s: float = math.inf) -> F64:
        """The torso carried to ``t`` at its velocity (capped at ``max_speed_m_s``, for at
        most ``horizon_s``)."""
        out: F64 = predicted_torsos([self], t, max_speed_m_s, horizon_s)[0]
        return out


def predicted_torsos(
    tracks: Sequence[Track], t: float, max_speed_m_s: float, horizon_s: float = math.inf
) -> F64:
    """``(T, K, 3)``: each track's torso carried to ``t`` at its velocity, capped at
    ``max_speed_m_s``, for at most ``horizon_s`` (a person unseen for longer may have
    stopped or turned: their gate grows instead); all the tracks of an update at once."""
    rows = []
    for k in tracks:  # a few tracks: a loop beats the array steps' overhead
        v = k.velocity
        x, y, z = v.tolist()
        speed = math.sqrt(x * x + y * y + z * z)
        if speed > max_speed_m_s:
            v = v * (max_speed_m_s / speed)
        rows.append(k.torso + v * min(max(t - k.torso_t, 0.0), horizon_s))
    out: F64 = np.array(rows)
    return out


@dataclass(frozen=True, slots=True)
class PeopleUpdate:
    """What one update decided."""

    matches: dict[tuple[str, int], int]
    """(camera, index of the person in that camera's list) -> track id."""
    ambiguous: tuple[int, ...]
    """Track ids whose assignment was ambiguous in this update."""
    started: tuple[int, ...]
    """Ids of the tracks this update started."""
    lost: tuple[int, ...]
    """Ids of the tracks this update declared lost."""
    dropped: tuple[int, ...]
    """Ids of the lost tracks this update forgot."""
    absorbed: frozenset[tuple[str, int]] = frozenset()
    """Matches by the camera's tracker id alone (the view at another depth along the
    camera's rays): the person's, to judge, but fed to neither their fuser nor their
    torso."""


@dataclass(frozen=True, slots=True)
class PeopleParams:
    """Association settings (``[fusion]``'s people keys when wired)."""

    gate_m: float = 0.5
    """Largest mean torso-joint distance at which a person can be a track."""
    max_speed_m_s: float = 2.0
    """A person's walking speed bound: the gate grows by it while a track goes unseen, and
    a track's predicted velocity is capped at it."""
    ambiguity_m: float = 0.15
    """Two costs closer than this cannot tell who is who."""
    hint_bonus_m: float = 0.02
    """How much a matching camera tracker id lowers a cost (ties only)."""
    confirm_frames: int = 3
    lost_timeout_s: float = 2.0
    velocity_smoothing: float = 0.5
    """Weight of the newest velocity estimate (0..1)."""
    fresh_s: float = 0.1
    """Cameras that saw a track this recently see it now (``[fusion] staleness_s``)."""
    duplicate_m: float = 1.0
    """Two tracks no camera sees together closer than this may be one person seen twice."""
    max_gate_m: float = 1.0
    """The gate grows with the time a track goes unseen up to this (a track hidden for
    long does not take whoever walks past where it was)."""
    hint_gate_m: float = 2.0
    """For a person whom the camera's tracker id says is the track's, the gate grows up to
    this instead of ``max_gate_m``, and is held against the cost (the unseen penalty in:
    a passer-by who turned back while hidden for 1.6 s came back 1.2 m from where the
    track was carried, cost 2.0, and got a new id without it)."""
    unseen_cost_m_s: float = 0.5
    """Added to a cost per second the track went unseen: a person goes to the track seen
    lately rather than to one hidden near them."""
    predict_horizon_s: float = 0.5
    """A track is predicted at its velocity for at most this long: one hidden for longer
    (behind someone, a torso no camera is sure of) may have stopped or turned, and its
    gate, which grows at ``max_speed_m_s`` while unseen, covers the rest (without the
    cap, a passer-by hidden for a second and seen again a metre short of the straight
    line got a new id)."""
    ghost_m: float = 0.3
    """Two people of one camera frame whose torsos lie closer than this are one body read
    twice: the one no track takes starts none (:meth:`PeopleTracker._on_someone`)."""
    along_ray_weight: float = 0.25
    """With camera origins: how much a distance along the camera's ray counts."""
    first_id: int = 0
    """The first track's id (the daemon gives 0 to the person of single-form lines)."""
    max_tracks: int | None = None
    """At most this many tracks active at once (the crowd fusion: ``[fusion] max_people``
    + 1): a person beyond it starts none and stays a stray, while the crowd reports more
    people followed than ``max_people`` (every zone UNKNOWN). Bounds the work a camera
    listing 16 people a frame makes: each active track's fuser steps on every frame."""
    lean_m: float = 0.2
    """How far an upright torso's joints may lie from above one another (a lean, a twist):
    a person and a track that share no torso joint (one camera sure of the hips, the
    track known by the shoulders) cost their torsos' distance across the floor plus this,
    and a match so made is ambiguous."""


def _nanmean(a: F64) -> F64:
    """Mean over the first axis ignoring NaN rows (NaN where every row is NaN), quietly."""
    ok = np.isfinite(a)
    if ok.all():  # the common case, without the masking
        mean: F64 = a.mean(axis=0)
        return mean
    n = ok.sum(axis=0)
    total = np.where(ok, a, 0.0).sum(axis=0)
    out: F64 = np.where(n > 0, total / np.maximum(n, 1), np.nan)
    return out


def torso_costs(
    people: F64, predicted: F64, origin: F64 | None = None, along_weight: float = 1.0
) -> F64:
    """``(P, T)``: median distance of each person's torso joints ``(P, K, 3)`` to each
    track's ``(T, K, 3)`` over the joints seen in both (inf where none is). ``origin``: the
    camera's centre (world); the part of each distance along the camera's ray counts
    ``along_weight`` times (a depth camera places a joint well across its ray and badly
    along it: a joint read at an occluder's or the background's depth moves along the ray
    only)."""
    diff = predicted[None] - people[:, None]  # (P, T, K, 3)
    square = (diff * diff).sum(axis=-1)  # (P, T, K)
    if origin is None:
        return _finite_median(np.sqrt(square))
    ray = people - origin
    ray = ray / np.sqrt((ray * ray).sum(axis=-1, keepdims=True))  # (P, K, 3)
    along = (diff * ray[:, None]).sum(axis=-1)
    across = np.maximum(square - along * along, 0.0)  # squared, across the ray
    return _finite_median(np.sqrt(across + (along_weight * along) ** 2))


ASSIGNMENT_BRANCHES = 500
"""The most branches :func:`assignment_doubt` walks (about 1.5 ms; five people who all fit
five tracks alike take 326): people who all fit all tracks alike (a camera listing 16
people at one spot, broken or hostile) would otherwise make it walk every permutation;
past it, every track with a rival is doubt."""


class _BudgetSpentError(Exception):
    """The walk passed :data:`ASSIGNMENT_BRANCHES`."""


def assignment_doubt(
    cost: F64,
    margin: float,
    best: Mapping[int, int] | None = None,
    budget: int = ASSIGNMENT_BRANCHES,
) -> set[int]:
    """Columns (tracks) whose person differs between the best assignment of ``cost``
    (``(P, T)``, :data:`_UNMATCHABLE` outside the gate) and any other within ``margin`` of
    it: the issue's "second-best assignment within a margin of the best", every such
    assignment, not only the second. ``best``: the best as column -> row, where the caller
    has it (``linear_sum_assignment`` of ``cost``, the pairs inside the gate).

    A person left to no track costs as much as a pair outside the gate (a new person is
    dear, so "somebody new and another track" is doubt only where it is about as cheap).
    The assignments within the margin are enumerated depth first, a branch cut once its
    cost and each remaining person's cheapest option pass the bound: a few people, so
    plain floats (each branch a few list steps; the array steps cost more). Past
    ``budget`` branches every track that a person fits beside another person or track
    inside the gate is doubt (more doubt than the walk would find, never less)."""
    rows = cost.tolist()
    options = [[(c, x) for c, x in enumerate(row) if x < _UNMATCHABLE] for row in rows]
    takers = [0] * (len(rows[0]) if rows else 0)
    for row in options:
        for c, _ in row:
            takers[c] += 1
    if all(len(row) < 2 for row in options) and all(n < 2 for n in takers):
        return set()  # no pair has a rival inside the gate: the assignment is the only one
    if best is None:
        r, c = linear_sum_assignment(cost)
        best = {
            j: i for i, j in zip(r.tolist(), c.tolist(), strict=True) if rows[i][j] < _UNMATCHABLE
        }
    chosen = dict(best)
    matched = set(chosen.values())
    bound = sum(rows[i][j] for j, i in chosen.items())
    bound += _UNMATCHABLE * sum(i not in matched for i in range(len(rows))) + margin
    # the least the people from row i on can add (each their cheapest option, alone)
    least = [0.0] * (len(rows) + 1)
    for i in range(len(rows) - 1, -1, -1):
        least[i] = least[i + 1] + min([x for _, x in options[i]] + [_UNMATCHABLE])
    found: set[int] = set()
    taken: dict[int, int] = {}
    branches = [budget]

    def walk(i: int, spent: float) -> None:
        if spent + least[i] >= bound:
            return
        branches[0] -= 1
        if branches[0] < 0:
            raise _BudgetSpentError
        if i == len(rows):
            found.update(k for k in chosen.keys() | taken.keys() if chosen.get(k) != taken.get(k))
            return
        for c, x in options[i]:
            if c not in taken:
                taken[c] = i
                walk(i + 1, spent + x)
                del taken[c]
        walk(i + 1, spent + _UNMATCHABLE)  # a new person

    try:
        walk(0, 0.0)
    except _BudgetSpentError:
        rivals = {c for c, n in enumerate(takers) if n > 1}
        return rivals | {c for row in options if len(row) > 1 for c, _ in row}
    return found


def _finite_median(d: F64) -> F64:
    """Median over the last axis of the finite values (inf where there are none)."""
    ordered = np.sort(d, axis=-1)  # NaN sorts last
    finite = np.isfinite(ordered)
    k = d.shape[-1]
    if k and finite.all():  # the common case: every joint in both
        mid: F64 = (
            ordered[..., k // 2]
            if k % 2
            else 0.5 * (ordered[..., k // 2 - 1] + ordered[..., k // 2])
        )
        return mid
    n = finite.sum(axis=-1)
    # the median of the first n sorted values as weights on them (exact: 1 on the middle
    # one, or 0.5 on the middle two)
    picked = (np.where(finite, ordered, 0.0) * _median_weights(k)[n]).sum(axis=-1)
    out: F64 = np.where(n > 0, picked, np.inf)
    return out


def _median_apart(a: list[list[float]], b: list[list[float]]) -> float:
    """The median distance between two torsos' joints (lists of ``[x, y, z]``) over the
    joints given in both (inf where none is): :func:`torso_costs` for one pair."""
    d = sorted(math.dist(p, q) for p, q in zip(a, b, strict=True) if math.isfinite(sum(p + q)))
    n = len(d)
    if not n:
        return math.inf
    return d[n // 2] if n % 2 else 0.5 * (d[n // 2 - 1] + d[n // 2])


@functools.cache
def _median_weights(k: int) -> F64:
    """``(k + 1, k)``: row n weighs the first n of k sorted values to their median."""
    w = np.zeros((k + 1, k))
    for n in range(1, k + 1):
        w[n, (n - 1) // 2] += 0.5
        w[n, n // 2] += 0.5
    w.setflags(write=False)
    return w


def floor_distances(people: F64, predicted: F64) -> F64:
    """``(P, T)``: how far apart each person's torso ``(P, K, 3)`` and each track's
    ``(T, K, 3)`` stand, across the floor (x, y): between the means of the joints each has
    (inf where either has none). An upright body's torso joints lie about above one
    another, so two views of one person that share no joint still stand together."""
    a, b = _floor_places(people), _floor_places(predicted)  # (P, 2), (T, 2); NaN: no joint
    diff = a[:, None] - b[None]
    out: F64 = np.sqrt((diff * diff).sum(axis=-1))
    return np.where(np.isfinite(out), out, np.inf)


def _floor_places(torsos: F64) -> F64:
    """``(N, 2)``: the mean (x, y) of each torso's ``(N, K, 3)`` joints that are given
    (NaN where none is)."""
    xy = torsos[..., :2]
    given = np.isfinite(xy[..., 0])
    n = given.sum(axis=1)[:, None]
    total = np.where(given[..., None], xy, 0.0).sum(axis=1)
    out: F64 = np.where(n > 0, total / np.maximum(n, 1), np.nan)
    return out


def _carried(torso: F64, predicted: F64, known: F64) -> F64:
    """``(K, 3)``: a track's new torso where views gave ``torso`` (NaN where they saw no
    joint): a joint no view saw goes with the body, at its ``predicted`` place moved as the
    seen joints were moved from theirs (left where it was, a walker's unseen hip stayed
    behind, a metre off after a few seconds, and the torso no longer fitted the person);
    where no joint was seen, or the joint was never known, as it was (``known``)."""
    seen = np.isfinite(torso).all(axis=1) & np.isfinite(predicted).all(axis=1)
    if not seen.any():
        return np.where(np.isfinite(torso), torso, known)
    shift = (torso[seen] - predicted[seen]).mean(axis=0)
    carried = np.where(np.isfinite(predicted), predicted + shift, known)
    out: F64 = np.where(np.isfinite(torso), torso, carried)
    return out


def _apart_at_depth(seen: F64, other: F64, origin: F64) -> float:
    """How far apart the camera's rays through ``seen`` and ``other`` (``(K, 3)`` torso
    joints, world) lie at the farther of their depths: the median over the joints given
    in both (inf where none is). A torso read at an occluder's depth lies on its person's
    rays, wherever along them."""
    a, b = seen - origin, other - origin
    da, db = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = np.linalg.norm(a / da[:, None] - b / db[:, None], axis=1)
    d = np.maximum(da, db) * chord
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else math.inf


def _apart_on_floor(seen: F64, other: F64, origin: F64) -> float:
    """:func:`_apart_at_depth` across the floor: between the camera's vertical planes
    through two torsos (``(K, 3)``, world), each at the mean (x, y) of the joints it has
    (inf where either has none). An upright torso's joints lie about above one another, so
    two views of one person that share no joint stand in one plane."""
    places = np.full((2, 1, 3), origin[2])  # at the camera's height: horizontal rays
    places[:, 0, :2] = _floor_places(np.stack([seen, other]))
    return _apart_at_depth(places[0], places[1], origin)


class PeopleTracker:
    """Person tracks over time; one :meth:`update` per fusion tick."""

    def __init__(self, params: PeopleParams | None = None) -> None:
        self.params = params or PeopleParams()
        self.tracks: dict[int, Track] = {}
        self.suspects: dict[tuple[int, int], float] = {}
        """(id, id) of two tracks that may be one person seen twice -> since when."""
        self._next_id = self.params.first_id

    @property
    def ids_used(self) -> int:
        """Tracks started so far (ids are never reused)."""
        return self._next_id - self.params.first_id

    @property
    def next_id(self) -> int:
        """The id the next track will get."""
        return self._next_id

    def active(self) -> list[Track]:
        """Tentative and confirmed tracks, by id."""
        return [k for _, k in sorted(self.tracks.items()) if k.state != "lost"]

    def update(
        self,
        t: float,
        seen: Mapping[str, Sequence[SeenPerson]],
        origins: Mapping[str, F64] | None = None,
    ) -> PeopleUpdate:
        """Match every camera's people at time ``t`` to the tracks (cameras in name order);
        ``origins``: each camera's centre in the world, for costs that weigh the depth
        along its rays less (:func:`torso_costs`)."""
        matches: dict[tuple[str, int], int] = {}
        ambiguous: set[int] = set()
        started: list[int] = []
        restarted: list[int] = []
        absorbed: set[tuple[str, int]] = set()
        seen_now: dict[int, list[tuple[str, F64, F64 | None]]] = {}
        for camera in sorted(seen):
            people = list(seen[camera])
            if not people:
                continue
            tracks = self.active()
            origin = None if origins is None else origins.get(camera)
            cost, upright = self._costs(t, camera, people, tracks, origin)
            taken: set[int] = set()
            if tracks:
                rows, cols = linear_sum_assignment(cost)
                best: dict[int, int] = {}
                for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                    if cost[r, c] >= _UNMATCHABLE:
                        continue
                    best[c] = r
                    k = tracks[c].id
                    matches[(camera, r)] = k
                    taken.add(r)
                    if upright[r, c]:  # no torso joint in common: who is who, unsure
                        self.tracks[k].ambiguous_t = t
                        ambiguous.add(k)
                    seen_now.setdefault(k, []).append((camera, people[r].joints, origin))
                    if people[r].hint is not None:
                        tracks[c].hints[camera] = people[r].hint
                found = self._ambiguous(cost, tracks, best)
                for k in found:
                    self.tracks[k].ambiguous_t = t
                ambiguous |= found
            matched = set(matches.values())
            for r, person in enumerate(people):
                if r in taken or not np.isfinite(person.joints[TORSO]).any():
                    continue  # no torso: nothing to follow (the judge counts it unplaced)
                k = self._at_other_depth(t, camera, person, origin, matched)
                if k is None and self._on_someone(person, [people[q] for q in taken]):
                    continue  # read off the person in front: a stray, judged by its view
                if k is None:
                    cap = self.params.max_tracks
                    if cap is not None and len(self.active()) >= cap:
                        continue  # more than the fusion follows: a stray, the cell UNKNOWN
                    k = self._start(t, camera, person)
                    started.append(k)
                elif self._one_camera_tentative(self.tracks[k], camera):
                    self._restart(self.tracks[k], t, person)
                    restarted.append(k)
                else:  # that person at another depth: theirs, but it moves nothing
                    absorbed.add((camera, r))
                    self.tracks[k].camera_t[camera] = self.tracks[k].last_t = t
                matched.add(k)
                matches[(camera, r)] = k
                if (camera, r) not in absorbed:
                    seen_now[k] = [(camera, person.joints, None)]
        for k, views in seen_now.items():
            self._refresh(self.tracks[k], t, views, k in started or k in restarted)
        lost, dropped = self._expire(t)
        self._suspect(t)
        return PeopleUpdate(
            matches, tuple(sorted(ambiguous)), tuple(started), lost, dropped, frozenset(absorbed)
        )

    # --- the steps of an update ----------------------------------------------------------
    def _costs(
        self,
        t: float,
        camera: str,
        people: list[SeenPerson],
        tracks: list[Track],
        origin: F64 | None = None,
    ) -> tuple[F64, NDArray[np.bool_]]:
        """``(P, T)``: gated torso costs, a matching tracker id slightly cheaper; and
        ``(P, T)`` the pairs that share no torso joint, costed on the floor plan."""
        p = self.params
        if not tracks:
            return np.full((len(people), 0), _UNMATCHABLE), np.zeros((len(people), 0), bool)
        predicted = predicted_torsos(tracks, t, p.max_speed_m_s, p.predict_horizon_s)
        seen = np.stack([person.joints[TORSO] for person in people])
        d = torso_costs(seen, predicted, origin, p.along_ray_weight)
        upright = np.isinf(d)  # no torso joint in both: by their places on the floor
        if upright.any():
            d = np.where(upright, floor_distances(seen, predicted) + p.lean_m, d)
        unseen = [max(t - k.last_t, 0.0) for k in tracks]
        gate, late = np.array(
            [
                [min(p.gate_m + p.max_speed_m_s * u, p.max_gate_m) for u in unseen],
                [p.unseen_cost_m_s * u for u in unseen],
            ]
        )
        inside = d <= gate
        d = d + late  # a track seen now beats one unseen a while
        hints = [k.hints.get(camera) for k in tracks]
        for r, person in enumerate(people):
            if person.hint is None:
                continue
            for c, hint in enumerate(hints):
                if hint == person.hint:
                    d[r, c] = max(d[r, c] - p.hint_bonus_m, 0.0)
                    # the camera says it is them: as far as they may have walked since
                    # (held against the cost, which the unseen penalty has made larger)
                    reach = min(p.gate_m + p.max_speed_m_s * unseen[c], p.hint_gate_m)
                    inside[r, c] |= d[r, c] <= reach
        cost: F64 = np.where(inside, d, _UNMATCHABLE)
        return cost, upright

    def _ambiguous(
        self, cost: F64, tracks: list[Track], best: Mapping[int, int] | None = None
    ) -> set[int]:
        """Tracks that one person fits about as well as another track (one that another
        person of the camera fits better by more than the margin is theirs, not in
        doubt), or that two people of the camera fit about as well as each other, or
        whose person differs in another assignment within the margin of ``best``."""
        margin = self.params.ambiguity_m
        # a few people and tracks: plain floats beat the array steps' overhead; outside
        # the gate a cost is _UNMATCHABLE, finite and far above any in it
        rows = cost.tolist()
        if not rows or not rows[0]:
            return set()
        col_min = [min(col) for col in zip(*rows, strict=True)]
        found: set[int] = set()
        near_col = [0] * len(col_min)
        for row in rows:
            row_min = min(row)
            near = [
                c
                for c, x in enumerate(row)
                if x < _UNMATCHABLE and x - row_min < margin and not col_min[c] < x - margin
            ]
            if len(near) > 1:  # one person, two tracks
                found.update(tracks[c].id for c in near)
            for c, x in enumerate(row):
                if x < _UNMATCHABLE and x - col_min[c] < margin:
                    near_col[c] += 1
        found.update(tracks[c].id for c, n in enumerate(near_col) if n > 1)  # one track, two people
        # the whole assignment: another within the margin of the best (a person the rows
        # above leave out, whose best fit is a track taken by someone else)
        found.update(tracks[c].id for c in assignment_doubt(cost, margin, best))
        return found

    def _at_other_depth(
        self,
        t: float,
        camera: str,
        person: SeenPerson,
        origin: F64 | None,
        matched: set[int],
    ) -> int | None:
        """The track whose person this camera's unmatched ``person`` is, read at another
        depth along the camera's rays (an occluder's, the background's), its torso within
        the gate across the camera's rays through the person's: the track the camera saw
        within ``fresh_s`` under the person's tracker id; else the one track that some
        camera saw within ``fresh_s`` and that this camera's tracker does not tell apart
        from the person (it gave the track this id, though not lately, or none, or gives
        the person none), compared across the floor where the two share no torso joint
        (:func:`_apart_on_floor`, ``lean_m`` added). None: none, or two such tracks
        (whose, unknown)."""
        p = self.params
        if origin is None:
            return None
        torso = person.joints[TORSO]
        on_rays = []
        for track in self.active():
            if track.id in matched:
                continue
            told = track.hints.get(camera)  # the id the camera's tracker last gave them
            same = person.hint is not None and told == person.hint
            hinted = same and t - track.camera_t.get(camera, -math.inf) <= p.fresh_s
            other = None not in (told, person.hint) and not same
            if not hinted and (t - track.last_t > p.fresh_s or other):
                continue  # not seen now, or the camera's tracker tells them apart
            apart = _apart_at_depth(torso, track.torso, origin)
            if hinted:
                if apart <= p.gate_m:
                    return track.id
                continue
            if math.isinf(apart):  # no torso joint in both: upright, by the floor plan
                apart = _apart_on_floor(torso, track.torso, origin) + p.lean_m
            if apart <= p.gate_m:
                on_rays.append(track.id)
        return on_rays[0] if len(on_rays) == 1 else None

    def _on_someone(self, person: SeenPerson, followed: list[SeenPerson]) -> bool:
        """The camera's person lies on another of its people that a track follows (torsos
        within ``ghost_m``, closer than two bodies can be): a person hidden behind them,
        their torso read at the front one's depth, starts no track there."""
        torso = person.joints[TORSO]
        torso = torso[np.isfinite(torso).all(axis=1)]
        for other in followed:
            body = other.joints[np.isfinite(other.joints).all(axis=1)]
            if not body.size:
                continue
            # each torso joint's distance to the nearest joint of the other's body
            gaps = np.linalg.norm(torso[:, None] - body[None], axis=-1).min(axis=1)
            if float(np.median(gaps)) < self.params.ghost_m:
                return True
        return False

    @staticmethod
    def _one_camera_tentative(track: Track, camera: str) -> bool:
        return track.state == "tentative" and set(track.camera_t) == {camera}

    def _restart(self, track: Track, t: float, person: SeenPerson) -> None:
        """Place a tentative track anew at one view (its old place was one camera's word
        too, read at another depth)."""
        track.torso = person.joints[TORSO].copy()
        track.torso_t = t
        track.velocity = np.zeros(3)

    def _start(self, t: float, camera: str, person: SeenPerson) -> int:
        k = self._next_id
        self._next_id += 1
        self.tracks[k] = Track(
            id=k,
            state="tentative",
            torso=person.joints[TORSO].copy(),
            torso_t=t,
            velocity=np.zeros(3),
            last_t=t,
            seen_by=(camera,),
            camera_t={camera: t},
            hints={camera: person.hint} if person.hint is not None else {},
        )
        return k

    def _refresh(
        self, track: Track, t: float, views: list[tuple[str, F64, F64 | None]], new: bool
    ) -> None:
        """A track seen at ``t`` by ``views`` (camera, joints, camera centre or None): torso,
        velocity, state."""
        p = self.params
        if t - track.followed_t > p.fresh_s and not new:  # not followed by its fused skeleton
            at = track.predicted(t, p.max_speed_m_s, p.predict_horizon_s)
            moved = [self._toward(track, t, at, j[TORSO], origin) for _, j, origin in views]
            torso = _nanmean(np.stack(moved))
            self._move(track, t, _carried(torso, at, track.torso))
        track.last_t = t
        track.hits += 1
        for camera, _, _ in views:
            track.camera_t[camera] = t
        track.seen_by = tuple(sorted(c for c, s in track.camera_t.items() if t - s <= p.fresh_s))
        if track.state == "tentative" and (
            track.hits >= p.confirm_frames or len(track.seen_by) > 1
        ):
            track.state = "confirmed"

    def _toward(self, track: Track, t: float, predicted: F64, seen: F64, origin: F64 | None) -> F64:
        """``(K, 3)``: where one camera's view ``seen`` puts the track's torso, from its
        ``predicted`` place at ``t``. Across the camera's ray all the way; along it (depth,
        which an occluder or the background can be read for) by ``along_ray_weight`` of the
        way and at most as far as a person walks in the time; NaN where the view has no
        joint."""
        p = self.params
        at = np.where(np.isfinite(predicted), predicted, seen)
        diff = seen - at
        if origin is None:
            out: F64 = at + diff
            return out
        ray = seen - origin
        ray = ray / np.linalg.norm(ray, axis=1, keepdims=True)
        along = np.einsum("kd,kd->k", diff, ray)
        step = p.along_ray_weight * along
        limit = 0.05 + p.max_speed_m_s * max(t - track.torso_t, 0.0)
        step = np.clip(step, -limit, limit)
        moved: F64 = at + (diff - along[:, None] * ray) + step[:, None] * ray
        return moved

    def _move(self, track: Track, t: float, torso: F64) -> None:
        """Put the track's torso at ``torso`` as of ``t``, its velocity smoothed."""
        dt = t - track.torso_t
        if dt > 1e-6:
            step = _nanmean(torso - track.torso) / dt
            if np.isfinite(step).all():
                w = self.params.velocity_smoothing
                track.velocity = (1.0 - w) * track.velocity + w * step
        track.torso = torso
        track.torso_t = t

    def follow(self, k: int, t: float, joints: F64) -> None:
        """Track ``k``'s person as fused at ``t`` (world joints ``(J, 3)``): their torso, a
        steadier place to predict from than the latest camera's view (which may have read
        an occluder's depth)."""
        track = self.tracks.get(k)
        torso = joints[TORSO]
        if track is None or track.state == "lost" or not np.isfinite(torso).all():
            return
        if t - track.followed_t > self.params.fresh_s:
            track.velocity = np.zeros(3)  # from views until now: start afresh
            track.torso, track.torso_t = torso.copy(), t
        else:
            self._move(track, t, torso.copy())
        track.followed_t = t

    def _expire(self, t: float) -> tuple[tuple[int, ...], tuple[int, ...]]:
        p = self.params
        lost, dropped = [], []
        for k, track in list(self.tracks.items()):
            if track.state != "lost" and t - track.last_t > p.lost_timeout_s:
                track.state = "lost"
                track.lost_t = t
                lost.append(k)
            elif track.state == "lost" and t - track.lost_t > p.lost_timeout_s:
                del self.tracks[k]
                dropped.append(k)
        return tuple(lost), tuple(dropped)

    def _suspect(self, t: float) -> None:
        """Update :attr:`suspects`: fresh tracks no camera sees together, close together."""
        p = self.params
        fresh = [k for k in self.active() if t - k.last_t <= p.fresh_s]
        now: set[tuple[int, int]] = set()
        apart = [  # pairs that no camera sees together (the rest need no distance)
            (a, b)
            for i, a in enumerate(fresh)
            for b in fresh[i + 1 :]
            if not set(a.seen_by) & set(b.seen_by)
        ]
        for a, b in apart:  # a pair or two: plain floats beat the array steps' overhead
            if _median_apart(a.torso.tolist(), b.torso.tolist()) < p.duplicate_m:
                now.add((a.id, b.id))
        self.suspects = {pair: self.suspects.get(pair, t) for pair in sorted(now)}

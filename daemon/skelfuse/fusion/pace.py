"""How fast the fused skeleton moves, for radii that know a still body from a moving one.

The fuser's error bounds carry a long tail, and the tail lies in motion: on the radii
calibration motions (``skelfuse bench radii``) every whole-body frame this meter judged
slow (its fastest fused joint under 0.75 m/s for the last half second) needed a scale of
at most 0.2 on one draw and 0.5 on another, while frames in motion needed up to 3.3 and 8
(``docs/results.md``). So the
radius scale follows the skeleton's pace (:func:`scale_at`), measured here from the fused
joints alone: each joint's displacement over a baseline of at least
:data:`BASELINE_S`, the fastest joint, held at its peak for ``hold_s``. Where the pace is
not known (no baseline yet, no joint placed at both ends, a gap in the data, time run
backwards) it is infinite: the full scale.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

BASELINE_S = 0.2
"""The shortest time over which a joint's displacement gives its speed (shorter, and the
fused joints' jitter reads as speed)."""
MAX_BASELINE_S = 0.4
"""A baseline longer than this (a gap in the data) says nothing of the motion within it."""


class PaceMeter:
    """The fused skeleton's fastest joint speed (m/s): the newest (:attr:`speed_m_s`) and
    its peak over the last ``hold_s`` (what :meth:`update` returns)."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self.speed_m_s = math.inf
        """The fastest joint's mean speed over the newest baseline (inf: not known)."""
        self._joints: deque[tuple[float, F64]] = deque()
        self._times: deque[float] = deque()
        self._speeds: deque[float] = deque()
        """The speeds of the last ``hold_s`` and their tick times (two queues: the peak
        is then one ``max`` in C, a fifth of a tick's cost here)."""

    def reset(self) -> None:
        """Forget the motion (a new person, or no skeleton): the pace is unknown again."""
        self._joints.clear()
        self._times.clear()
        self._speeds.clear()
        self.speed_m_s = math.inf

    def update(self, t: float, joints: F64) -> float:
        """Take the fused joints ``(J, 3)`` at tick time ``t``; returns the peak of the
        fastest joint's speed over the last ``hold_s`` (inf: not known)."""
        if self._joints and t < self._joints[-1][0]:
            self.reset()  # time ran backwards: nothing measured before it holds
        base = None
        while self._joints and t - self._joints[0][0] >= BASELINE_S:
            base = self._joints.popleft()  # the newest entry at least a baseline old
        if base is not None:
            self._joints.appendleft(base)  # it may serve the next tick too
        self._joints.append((t, joints.copy()))
        speed = math.inf
        if base is not None and t - base[0] <= MAX_BASELINE_S:
            step = joints - base[1]
            moved = np.einsum("jd,jd->j", step, step)  # squared: one root for the fastest
            fastest = float(moved.max())
            if not math.isfinite(fastest):  # a joint not placed at either end: the others
                placed = np.isfinite(moved)
                fastest = float(moved[placed].max()) if placed.any() else math.inf
            speed = math.sqrt(fastest) / (t - base[0])
        self.speed_m_s = speed
        self._times.append(t)
        self._speeds.append(speed)
        while t - self._times[0] > self.hold_s:
            self._times.popleft()
            self._speeds.popleft()
        return max(self._speeds)


def scale_at(
    pace_m_s: float, slow_scale: float, full_scale: float, slow_m_s: float, full_m_s: float
) -> float:
    """The radius scale at a pace: ``slow_scale`` up to ``slow_m_s``, ``full_scale`` from
    ``full_m_s`` (and where the pace is not known), linear between; never above
    ``full_scale`` nor below the smaller of the two."""
    if not math.isfinite(pace_m_s) or pace_m_s >= full_m_s:
        return full_scale
    if pace_m_s <= slow_m_s:
        return min(slow_scale, full_scale)
    share = (pace_m_s - slow_m_s) / (full_m_s - slow_m_s)
    return min(slow_scale + share * (full_scale - slow_scale), full_scale)

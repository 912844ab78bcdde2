"""Nominal link-length capture per camera (Sec. 2.3).

Each frame's link lengths are divided by the spine length. Once ``window`` frames are in,
the lengths are captured when the sum over links of the ratios' standard deviation over
the window is under ``max_ratio_std_sum`` and the ratios are under ``max_ratio``; the
nominal lengths are then the mean lengths over the window.

The paper's thresholds (``LengthCaptureParams.paper()``) do not converge under
realistic depth noise: about 1 cm at 1.2 m gives each link length a spread of 1.5-2 cm,
each ratio a std of about 0.05 and their sum over seven ratios about 0.35, three times
the paper's 0.1; and a single occluded or mis-placed joint (the wall behind the person
read as the wrist) throws the plain std far off for the whole window. The defaults
therefore use robust statistics (the spread is 1.4826 x the median absolute deviation,
the centre is the median, nominal lengths are the median over the window) and a sum
threshold of 0.5; ``docs/fusion.md`` gives the measured convergence times. The ratio
check applies to the window's centre ratio by default (``ratio_check = "mean"``): a
single noisy upper-arm ratio (nominal 0.85) crosses 1 now and then; ``"every"`` is the
literal per-frame form.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from skelfuse.skeleton import Link

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LengthCaptureParams:
    """Thresholds of the length capture."""

    window: int = 20
    """Frames in the window (paper: 20)."""
    max_ratio_std_sum: float = 0.9
    """Sum over links of the spread of length / spine length over the window (paper: 0.1)."""
    max_ratio: float = 1.0
    """Ratios must be under this (paper: 1, the spine being the longest link)."""
    ratio_check: str = "mean"
    """``"mean"``: the window's centre ratio of each link; ``"every"``: every frame's ratio."""
    robust: bool = True
    """Median and 1.4826 x MAD instead of mean and std (paper: mean and std)."""
    per_link: bool = True
    """Each link fills its own window from the frames where it was measured (paper: only
    frames with every link measured count)."""

    @staticmethod
    def paper() -> LengthCaptureParams:
        """The thresholds as published (Sec. 2.3)."""
        return LengthCaptureParams(
            max_ratio_std_sum=0.1, ratio_check="every", robust=False, per_link=False
        )


class LengthCapture:
    """Collects one camera's link lengths until they are stable; then holds the nominal ones."""

    def __init__(self, params: LengthCaptureParams) -> None:
        self.params = params
        self._window: deque[F64] = deque(maxlen=params.window)
        self._per_link: list[deque[float]] = [deque(maxlen=params.window) for _ in Link]
        self.nominal: F64 | None = None
        """``(L,)`` metres once captured, else None."""
        self.spread: F64 | None = None
        """``(L,)`` the captured lengths' spread (m, std or 1.4826 x MAD of the window)."""
        self.last_std_sum = float("inf")
        """The last window's sum of ratio spreads (for progress display)."""

    def reset(self) -> None:
        """Forget everything: a new person may be in view."""
        self._window.clear()
        for d in self._per_link:
            d.clear()
        self.nominal = None
        self.spread = None
        self.last_std_sum = float("inf")

    @property
    def frames(self) -> int:
        """Samples collected so far (per link: those of the link with the fewest)."""
        if self.params.per_link:
            return min(len(d) for d in self._per_link)
        return len(self._window)

    def push(self, lengths: F64) -> bool:
        """Add one frame's ``(L,)`` lengths (NaN where a link was not measured).

        Returns True when the lengths have been captured (now or before).
        """
        if self.nominal is not None:
            return True
        if self.params.per_link:
            return self._push_per_link(lengths)
        if not np.all(np.isfinite(lengths)) or lengths[Link.SPINE] <= 0.0:
            return False  # the paper's form counts complete frames only
        self._window.append(lengths)
        p = self.params
        if len(self._window) < p.window:
            return False
        win = np.array(self._window)
        ratios = win / win[:, Link.SPINE : Link.SPINE + 1]
        others = ratios[:, np.arange(win.shape[1]) != Link.SPINE]
        centre = np.median(others, axis=0) if p.robust else others.mean(axis=0)
        self.last_std_sum = float(_spread(others, p.robust).sum())
        checked = centre if p.ratio_check == "mean" else others
        if self.last_std_sum < p.max_ratio_std_sum and bool(np.all(checked < p.max_ratio)):
            self.nominal = np.median(win, axis=0) if p.robust else win.mean(axis=0)
            self.spread = _spread(win, p.robust)
            return True
        return False

    def _push_per_link(self, lengths: F64) -> bool:
        """Each link fills its own window, so a partly hidden person is still measured; the
        ratios are taken against the window's spine length."""
        for link, value in zip(Link, lengths, strict=True):
            if np.isfinite(value) and value > 0.0:
                self._per_link[link].append(float(value))
        p = self.params
        if min(len(d) for d in self._per_link) < p.window:
            return False
        centre, spread, std_sum, ok = _checked_centres([np.array(d) for d in self._per_link], p)
        self.last_std_sum = std_sum
        if ok:
            self.nominal, self.spread = centre, spread
            return True
        return False

    def link_samples(self, link: Link) -> deque[float]:
        """The per-link window of ``link`` (per-link capture)."""
        return self._per_link[link]


PRIOR_LENGTHS_M: F64 = np.array([0.40, 0.10, 0.19, 0.19, 0.35, 0.275, 0.35, 0.275])
"""An average adult's link lengths (m, link order) between a small (5th-percentile woman)
and a large adult (99th-percentile man), DIN 33402-2 and ISO 7250-1: pelvis to shoulders
0.42-0.60 m (0.8 of it the spine link), half the shoulder breadth 0.16-0.22 m, shoulder
to elbow 0.30-0.40 m, elbow to wrist 0.22-0.33 m."""
PRIOR_SPREAD_M: F64 = np.array([0.075, 0.02, 0.03, 0.03, 0.05, 0.055, 0.05, 0.055])
"""How far a person's link may be from :data:`PRIOR_LENGTHS_M` (half the range above)."""
for _a in (PRIOR_LENGTHS_M, PRIOR_SPREAD_M):
    _a.setflags(write=False)


def _spread(win: F64, robust: bool) -> F64:
    """``(L,)`` spread of a window ``(N, L)`` of lengths: 1.4826 x MAD or the std."""
    if robust:
        out: F64 = 1.4826 * np.median(np.abs(win - np.median(win, axis=0)), axis=0)
        return out
    return np.asarray(win.std(axis=0), dtype=np.float64)


def _checked_centres(win: list[F64], p: LengthCaptureParams) -> tuple[F64, F64, float, bool]:
    """Per-link centres of the windows, their spreads (m), their ratio-spread sum against
    the spine, and whether they pass the Sec. 2.3 checks."""
    if p.robust:
        centre = np.array([np.median(w) for w in win])
        spread = np.array(
            [1.4826 * np.median(np.abs(w - c)) for w, c in zip(win, centre, strict=True)]
        )
    else:
        centre = np.array([w.mean() for w in win])
        spread = np.array([w.std() for w in win])
    spine = centre[Link.SPINE]
    others = np.arange(len(win)) != Link.SPINE
    std_sum = float((spread[others] / spine).sum())
    ok = std_sum < p.max_ratio_std_sum and bool(np.all(centre[others] / spine < p.max_ratio))
    return centre, spread, std_sum, ok


def pooled_nominal(captures: list[LengthCapture]) -> tuple[F64, F64] | None:
    """Lengths from several cameras' per-link windows together, when no camera alone has
    every link (one camera never sees a shoulder well, another does): each link from the
    cameras whose window of it is full, checked as one capture; with their spread (m).
    None until every link is covered and the checks pass."""
    if not captures or not captures[0].params.per_link:
        return None
    p = captures[0].params
    win = []
    for link in Link:
        full = [
            np.array(c.link_samples(link))
            for c in captures
            if len(c.link_samples(link)) >= p.window
        ]
        if not full:
            return None
        win.append(np.concatenate(full))
    centre, spread, _, ok = _checked_centres(win, p)
    return (centre, spread) if ok else None

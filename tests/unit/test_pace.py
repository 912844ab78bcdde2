"""The fused skeleton's pace and the radius scale it picks (issue "availability")."""

import math

import numpy as np

from skelfuse.fusion.pace import BASELINE_S, PaceMeter, scale_at

RATE = 30.0


def _joints(x: float) -> np.ndarray:
    out = np.zeros((11, 3))
    out[:, 0] = x
    return out


def _feed(meter: PaceMeter, speed: float, t0: float, t1: float, x0: float = 0.0) -> list[float]:
    """Joints moving along x at ``speed`` from ``t0`` to ``t1``; the meter's answers."""
    return [meter.update(t, _joints(x0 + speed * (t - t0))) for t in np.arange(t0, t1, 1 / RATE)]


def test_the_pace_is_the_fastest_joint_held_at_its_peak():
    meter = PaceMeter(hold_s=0.5)
    first = _feed(meter, 0.0, 0.0, 1.0)
    young = int(BASELINE_S * RATE)
    assert all(math.isinf(v) for v in first[:young])  # no baseline yet: not known
    assert first[-1] == 0.0  # still, once half a second has passed
    moving = _feed(meter, 1.2, 1.0, 2.0)
    assert abs(moving[-1] - 1.2) < 1e-6
    stopped = _feed(meter, 0.0, 2.0, 3.0, x0=1.2)
    assert stopped[int(0.3 * RATE)] > 0.5  # the peak held after the stop
    assert stopped[-1] == 0.0  # and let go after hold_s
    joints = _joints(1.2)
    joints[3, 0] += 0.5  # one joint jumps 0.5 m: the fastest one sets the pace
    assert meter.update(3.0, joints) > 2.0
    assert meter.speed_m_s > 2.0


def test_a_pace_not_known_is_infinite():
    """A gap in the data, time run backwards, no joint placed: the full scale's case."""
    meter = PaceMeter(hold_s=0.0)
    _feed(meter, 0.0, 0.0, 1.0)
    assert meter.update(2.0, _joints(0.0)) == math.inf  # 1 s without data
    _feed(meter, 0.0, 2.0, 3.0)
    assert meter.update(1.0, _joints(0.0)) == math.inf  # backwards: forgotten
    _feed(meter, 0.0, 1.0, 2.0)
    hidden = _joints(0.0)
    hidden[4:] = np.nan  # some joints not placed: the others tell
    assert meter.update(2.0, hidden) == 0.0
    assert meter.update(2.05, np.full((11, 3), np.nan)) == math.inf
    meter.reset()
    assert meter.update(3.0, _joints(0.0)) == math.inf
    assert meter.speed_m_s == math.inf


def test_the_scale_is_linear_in_the_pace_between_the_slow_and_the_full_one():
    def at(pace: float) -> float:
        return scale_at(pace, 1.0, 2.8, 0.75, 1.0)

    assert at(0.0) == at(0.75) == 1.0
    assert at(1.0) == at(5.0) == at(math.inf) == at(math.nan) == 2.8
    assert abs(at(0.875) - 1.9) < 1e-9
    assert scale_at(0.1, 3.0, 2.8, 0.75, 1.0) == 2.8  # never above the full scale

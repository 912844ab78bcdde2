"""The radii calibration's arithmetic (``skelfuse bench radii``), on needs made up to
show each rule."""

import numpy as np

from skelfuse.bench.radii import COVERAGE_GOAL, _paces, _scales, calibrate
from skelfuse.fusion.params import IMPROVED

SLOW, FULL = IMPROVED.radius_scale_slow, IMPROVED.radius_scale


def test_the_slow_scale_covers_every_slow_frame_and_the_full_one_the_goal_of_all():
    rng = np.random.default_rng(3)
    n = 20_000
    used = np.where(np.arange(n) % 3 == 0, SLOW, FULL)  # a third of the frames slow
    used[1::7] = (SLOW + FULL) / 2  # some between
    need = rng.exponential(0.3, n)
    need[used == SLOW] = rng.uniform(0.0, 0.63, (used == SLOW).sum())
    need[5] = 9.0  # a full-scale frame far out in the tail
    slow, full = calibrate(need, used, _paces(used, IMPROVED)["slow"], IMPROVED)
    assert slow == 0.7  # the largest slow need (0.63...), rounded up to a tenth
    covered = need <= _scales(used, IMPROVED, slow, full)
    assert covered.mean() >= COVERAGE_GOAL
    assert covered[used == SLOW].all()
    tighter = need <= _scales(used, IMPROVED, slow, round(full - 0.1, 1))
    assert tighter.mean() < COVERAGE_GOAL  # the least full scale that reaches the goal


def test_other_scales_move_each_frame_along_its_own_pace():
    used = np.array([SLOW, (SLOW + FULL) / 2, FULL])
    np.testing.assert_allclose(_scales(used, IMPROVED, 0.5, 3.0), [0.5, 1.75, 3.0])
    paces = _paces(used, IMPROVED)
    assert [k for k in paces if paces[k][1]] == ["between"]

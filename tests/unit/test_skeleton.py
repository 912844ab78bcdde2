import numpy as np
import pytest

from skelfuse.fusion import kinematics
from skelfuse.sim.body import PersonShape, pose
from skelfuse.skeleton import (
    BLAZEPOSE_INDEX,
    COCO_INDEX,
    SPINE_FRACTION,
    Joint,
    Link,
    derive_confidence,
    derive_joints,
    from_blazepose,
    from_coco,
)


def test_blazepose_adapter_picks_the_right_landmarks_and_derives():
    lm = np.arange(33 * 3, dtype=float).reshape(33, 3)
    j = from_blazepose(lm)
    np.testing.assert_array_equal(j[Joint.LEFT_WRIST], lm[15])
    np.testing.assert_array_equal(j[Joint.RIGHT_HIP], lm[24])
    np.testing.assert_allclose(j[Joint.PELVIS], (lm[23] + lm[24]) / 2)
    np.testing.assert_allclose(j[Joint.SHOULDER_MID], (lm[11] + lm[12]) / 2)
    np.testing.assert_allclose(
        j[Joint.SPINE], j[Joint.PELVIS] + SPINE_FRACTION * (j[Joint.SHOULDER_MID] - j[Joint.PELVIS])
    )
    assert set(BLAZEPOSE_INDEX.values()) == {11, 12, 13, 14, 15, 16, 23, 24}


def test_coco_adapter_and_missing_joints():
    kp = np.arange(17 * 2, dtype=float).reshape(17, 2)
    kp[11] = np.nan  # left hip not seen
    j = from_coco(kp)
    np.testing.assert_array_equal(j[Joint.LEFT_ELBOW], kp[7])
    assert np.isnan(j[Joint.PELVIS]).all()
    assert np.isnan(j[Joint.SPINE]).all()
    assert np.isfinite(j[Joint.SHOULDER_MID]).all()
    assert set(COCO_INDEX.values()) == set(range(5, 13))
    with pytest.raises(ValueError, match=r"\(17, D\)"):
        from_coco(np.zeros((33, 2)))


def test_spine_is_the_longest_link_of_an_adult():
    shape = PersonShape()
    P = pose(shape, np.array([0.0, 1.0]), -np.pi / 2)
    _, lengths = kinematics.inverse(derive_joints(P[: len(Joint)]))
    others = np.delete(lengths, Link.SPINE)
    assert lengths[Link.SPINE] > others.max()


def test_a_derived_joint_is_as_sure_as_its_sources_on_average():
    """As lifting derives BlazePose visibilities: one hidden hip of two makes a doubtful
    pelvis only when the other is not sure either (the minimum was tried: a person turned
    sideways, one hip hidden behind the other, was never placed)."""
    conf = np.full(len(Joint), np.nan)
    conf[Joint.LEFT_HIP], conf[Joint.RIGHT_HIP] = 0.9, 0.3  # one hip hidden
    conf[Joint.LEFT_SHOULDER], conf[Joint.RIGHT_SHOULDER] = 0.8, 0.2
    out = derive_confidence(conf)
    assert out[Joint.PELVIS] == pytest.approx(0.6)
    assert out[Joint.SHOULDER_MID] == pytest.approx(0.5)
    assert out[Joint.SPINE] == pytest.approx(0.55)
    conf[Joint.RIGHT_SHOULDER] = np.nan  # not reported: the midpoint has no confidence
    assert np.isnan(derive_confidence(conf)[Joint.SHOULDER_MID])
    conf[Joint.PELVIS] = 0.7  # given values are kept
    assert derive_confidence(conf)[Joint.PELVIS] == 0.7

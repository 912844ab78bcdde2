import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skelfuse.geometry import calibration, transforms


def known_transform():
    R = Rotation.from_euler("zyx", [40, -10, 5], degrees=True).as_matrix()
    return transforms.make(R, np.array([1.2, -0.4, 0.3]))


def test_three_point_recovers_a_known_transform():
    T = known_transform()
    rng = np.random.default_rng(0)
    pts_b = rng.normal(size=(50, 3, 3)) * 0.3 + [0, 0, 1.5]
    pts_a = transforms.apply(T, pts_b)
    res = calibration.three_point_camera_to_camera(pts_a, pts_b)
    np.testing.assert_allclose(res.transform, T, atol=1e-9)
    assert res.residual_rms_m < 1e-9
    assert res.method == "three-point"


def test_robot_three_point_camera_to_world():
    T = known_transform()  # camera -> world
    world = np.array([[0.4, 0.0, 0.3], [0.0, 0.4, 0.3], [0.0, 0.0, 0.8]])
    cam = transforms.apply(transforms.invert(T), world)
    res = calibration.robot_three_point(world, cam)
    np.testing.assert_allclose(res.transform, T, atol=1e-9)


def test_collinear_points_are_refused():
    with pytest.raises(ValueError, match="collinear"):
        transforms.frame_from_three_points(np.zeros(3), np.ones(3), 2 * np.ones(3))


def test_robust_fit_ignores_outliers_and_beats_three_point_under_noise():
    T = known_transform()
    rng = np.random.default_rng(1)
    src = rng.normal(size=(2000, 3)) * 0.4 + [0, 1, 1.5]
    dst = transforms.apply(T, src) + rng.normal(0, 0.01, src.shape)
    bad = rng.random(2000) < 0.15
    dst[bad] += rng.normal(0, 0.5, (bad.sum(), 3))
    res = calibration.robust_rigid_fit(src, dst)
    d = transforms.invert(T) @ res.transform
    assert transforms.rotation_angle_deg(d[:3, :3]) < 0.2
    assert np.linalg.norm(res.transform[:3, 3] - T[:3, 3]) < 0.005
    assert res.n_inliers < 2000 - 0.8 * bad.sum()
    tp = calibration.three_point_camera_to_camera(
        dst[:1998].reshape(-1, 3, 3), src[:1998].reshape(-1, 3, 3)
    )
    d3 = transforms.invert(T) @ tp.transform
    assert transforms.rotation_angle_deg(d3[:3, :3]) > transforms.rotation_angle_deg(d[:3, :3])


def test_average_transforms_is_rigid():
    T = known_transform()
    rng = np.random.default_rng(2)
    Ts = []
    for _ in range(100):
        dR = Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
        Ts.append(T @ transforms.make(dR, rng.normal(0, 0.01, 3)))
    avg = calibration.average_transforms(np.array(Ts))
    assert transforms.is_rigid(avg)
    elementwise = np.mean(Ts, axis=0)
    assert not transforms.is_rigid(elementwise)  # why a rotation average is needed

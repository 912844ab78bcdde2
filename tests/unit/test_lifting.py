import numpy as np

from skelfuse import lifting
from skelfuse.lifting import ArrayDepth, Intrinsics, LiftingParams
from skelfuse.skeleton import N_JOINTS, Joint

K = Intrinsics(640, 480, 460.0, 460.0, 319.5, 239.5)


def test_project_deproject_round_trip():
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.5, -0.4, 0.8], [0.5, 0.4, 3.0], (100, 3))
    np.testing.assert_allclose(K.deproject(K.project(p), p[:, 2]), p, atol=1e-12)


def test_patch_depth_survives_holes_edges_and_background():
    img = np.full((480, 640), 3200, dtype=np.uint16)  # wall at 3.2 m
    img[200:260, 300:312] = 1500  # a wrist 12 px wide at 1.5 m
    rng = np.random.default_rng(1)
    holes = rng.random(img.shape) < 0.3
    img[holes] = 0
    px = np.full((N_JOINTS, 2), np.nan)
    px[Joint.LEFT_WRIST] = [309.0, 230.0]  # near the edge: part of the patch is wall
    out = lifting.lift_keypoints(px, ArrayDepth(img), K, LiftingParams(patch_radius=2))
    assert abs(out[Joint.LEFT_WRIST, 2] - 1.5) < 1e-9
    assert np.isnan(out[Joint.LEFT_ELBOW]).all()


def test_all_holes_means_not_seen():
    img = np.zeros((480, 640), dtype=np.uint16)
    px = np.full((N_JOINTS, 2), np.nan)
    px[Joint.LEFT_HIP] = [100.0, 100.0]
    out = lifting.lift_keypoints(px, ArrayDepth(img), K, LiftingParams())
    assert np.isnan(out).all()


def test_surface_to_centre_moves_along_the_ray():
    p = np.zeros((N_JOINTS, 3))
    p[:] = [0.3, 0.0, 1.2]
    out = lifting.surface_to_centre(p)
    d = np.linalg.norm(out - p, axis=1)
    np.testing.assert_allclose(d, lifting.JOINT_SURFACE_DEPTH_M, atol=1e-12)
    np.testing.assert_allclose(np.cross(out, p), 0.0, atol=1e-12)


def test_depth_step_score_sees_an_occluder_on_the_torso():
    img = np.full((480, 640), 2000, dtype=np.uint16)
    px = np.full((N_JOINTS, 2), np.nan)
    px[Joint.LEFT_HIP], px[Joint.RIGHT_HIP] = [280.0, 300.0], [360.0, 300.0]
    px[Joint.LEFT_SHOULDER], px[Joint.RIGHT_SHOULDER] = [270.0, 180.0], [370.0, 180.0]
    params = LiftingParams()
    clean = lifting.depth_step_score(px, ArrayDepth(img), K, params)
    assert clean == 0.0
    img[250:320, 330:345] = 1100  # a robot link 0.9 m in front of the hip line
    step = lifting.depth_step_score(px, ArrayDepth(img), K, params)
    assert step is not None
    assert abs(step - 0.9) < 1e-9
    px[Joint.LEFT_HIP] = np.nan
    assert lifting.depth_step_score(px, ArrayDepth(img), K, params) is None


def test_model_landmarks_are_placed_by_the_hip_depth():
    img = np.full((480, 640), 1800, dtype=np.uint16)
    lm = np.zeros((N_JOINTS, 3))
    lm[Joint.LEFT_WRIST] = [0.2, -0.3, -0.1]
    out = lifting.place_model_landmarks(
        lm, np.array([319.5, 239.5]), ArrayDepth(img), K, LiftingParams()
    )
    np.testing.assert_allclose(out[Joint.LEFT_WRIST], [0.2, -0.3, 1.7], atol=1e-9)
    back = lifting.place_model_landmarks(
        lm, np.array([319.5, 239.5]), ArrayDepth(img), K, LiftingParams(), 0.1
    )
    np.testing.assert_allclose(back[Joint.LEFT_WRIST, 2], 1.8, atol=1e-9)


def test_model_landmarks_anchored_by_their_sure_joints_ignore_a_hip_pixel_on_the_background():
    """The pixel between the hips sees the wall behind the person (3.2 m, the body at 2 m):
    placed by it, the whole skeleton is 1.2 m too far; anchored by the surely seen joints'
    own depths, it lies where the joints are."""
    img = np.full((480, 640), 2000, dtype=np.uint16)
    img[235:245, 315:325] = 3200  # background between the legs
    px = np.full((N_JOINTS, 2), np.nan)
    px[Joint.LEFT_HIP], px[Joint.RIGHT_HIP] = [290.0, 240.0], [350.0, 240.0]
    px[Joint.LEFT_SHOULDER], px[Joint.RIGHT_SHOULDER] = [280.0, 120.0], [360.0, 120.0]
    px[Joint.LEFT_WRIST], px[Joint.RIGHT_WRIST] = [250.0, 230.0], [390.0, 230.0]
    seen = np.isfinite(px).all(axis=1)
    centres = lifting.surface_to_centre(K.deproject(px, np.full(N_JOINTS, 2.0)))
    hip_mid = 0.5 * (centres[Joint.LEFT_HIP] + centres[Joint.RIGHT_HIP])
    landmarks = centres - hip_mid
    depth, params = ArrayDepth(img), LiftingParams()
    by_hip = lifting.place_model_landmarks(landmarks, np.array([320.0, 240.0]), depth, K, params)
    assert np.nanmin(np.linalg.norm(by_hip - centres, axis=1)) > 1.0
    conf = np.where(seen, 0.9, np.nan)
    anchored = lifting.anchor_model_landmarks(landmarks, px, conf, depth, K, params)
    assert anchored is not None
    np.testing.assert_allclose(anchored[seen], centres[seen], atol=1e-9)
    doubtful = np.where(seen, 0.3, np.nan)
    assert lifting.anchor_model_landmarks(landmarks, px, doubtful, depth, K, params) is None

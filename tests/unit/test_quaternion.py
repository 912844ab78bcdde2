import numpy as np
from scipy.spatial.transform import Rotation

from skelfuse.fusion import kinematics
from skelfuse.geometry import quaternion as quat
from skelfuse.skeleton import DOWN, LINK_REFERENCE_AXIS, UP, Joint, Link


def to_scipy(q):
    return Rotation.from_quat(np.roll(q, -1, axis=-1))  # scipy is (x, y, z, w)


def test_multiply_and_rotate_match_scipy():
    rng = np.random.default_rng(0)
    a = Rotation.random(50, random_state=1).as_quat()
    b = Rotation.random(50, random_state=2).as_quat()
    qa, qb = np.roll(a, 1, axis=-1), np.roll(b, 1, axis=-1)
    ab = quat.multiply(qa, qb)
    expected = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_matrix()
    np.testing.assert_allclose(to_scipy(ab).as_matrix(), expected, atol=1e-12)
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(quat.rotate(qa, v), Rotation.from_quat(a).apply(v), atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(qa), Rotation.from_quat(a).as_matrix(), atol=1e-12)
    for i in range(10):
        back = quat.from_matrix(Rotation.from_quat(a[i]).as_matrix())
        assert quat.angle_between(back, qa[i]) < 1e-7


def test_from_two_vectors_maps_reference_onto_direction():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(200, 3))
    for ref in (UP, DOWN):
        q = quat.from_two_vectors(ref, v)
        np.testing.assert_allclose(
            quat.rotate(q, np.broadcast_to(ref, v.shape)),
            v / np.linalg.norm(v, axis=1, keepdims=True),
            atol=1e-12,
        )
        # the shortest rotation: its angle is the angle between the two directions (Eq. 15)
        cos = v @ ref / np.linalg.norm(v, axis=1)
        np.testing.assert_allclose(quat.angle_from_reference(q), np.arccos(cos), atol=1e-9)
        # and scipy agrees on the rotation matrix
        np.testing.assert_allclose(
            to_scipy(q).apply(ref), v / np.linalg.norm(v, axis=1, keepdims=True), atol=1e-12
        )


def test_opposite_vector_still_rotates_onto_it():
    q = quat.from_two_vectors(UP, np.array([0.0, 0.0, -2.0]))
    np.testing.assert_allclose(quat.rotate(q, UP), [0.0, 0.0, -1.0], atol=1e-12)


def test_average_is_a_rotation_and_sign_blind():
    base = Rotation.from_euler("xyz", [0.3, -0.2, 1.0])
    rng = np.random.default_rng(4)
    noisy = [base * Rotation.from_rotvec(rng.normal(0, 0.02, 3)) for _ in range(200)]
    qs = np.array([np.roll(r.as_quat(), 1) for r in noisy])
    qs[::2] *= -1.0  # q and -q are one rotation
    avg = quat.average(qs)
    assert abs(np.linalg.norm(avg) - 1.0) < 1e-12
    assert quat.angle_between(avg, np.roll(base.as_quat(), 1)) < 0.005


def random_skeleton(rng):
    J = np.zeros((len(Joint), 3))
    J[Joint.PELVIS] = rng.normal(size=3)
    for link in Link:
        d = rng.normal(size=3)
        from skelfuse.skeleton import LINK_DISTAL, LINK_PROXIMAL

        J[LINK_DISTAL[link]] = J[LINK_PROXIMAL[link]] + rng.uniform(0.05, 0.5) * d / np.linalg.norm(
            d
        )
    return J


def test_fk_of_ik_returns_every_joint():
    rng = np.random.default_rng(5)
    for _ in range(200):
        J = random_skeleton(rng)
        q, lengths = kinematics.inverse(J)
        back = kinematics.forward(J[Joint.PELVIS], q, lengths)
        chain = [j for j in Joint if j not in (Joint.LEFT_HIP, Joint.RIGHT_HIP)]
        assert np.abs(back[chain] - J[chain]).max() < 1e-9


def test_fk_of_ik_at_the_singular_directions():
    J = np.zeros((len(Joint), 3))
    J[Joint.SPINE] = [0, 0, 0.4]
    J[Joint.SHOULDER_MID] = [0, 0, 0.5]
    J[Joint.LEFT_SHOULDER] = [0.2, 0, 0.5]
    J[Joint.RIGHT_SHOULDER] = [-0.2, 0, 0.5]
    J[Joint.LEFT_ELBOW] = [0.2, 0, 0.8]  # upper arm straight up: opposite its reference
    J[Joint.LEFT_WRIST] = [0.2, 0, 0.5]  # forearm straight down
    J[Joint.RIGHT_ELBOW] = [-0.2, 0, 0.2]
    J[Joint.RIGHT_WRIST] = [-0.2, 0, -0.1]
    q, lengths = kinematics.inverse(J)
    back = kinematics.forward(J[Joint.PELVIS], q, lengths)
    assert np.abs(back[:9] - J[:9]).max() < 1e-9


def test_no_jump_when_a_forearm_hangs_straight_down():
    """A forearm swinging through straight down: q changes as little as the direction does."""
    ref = LINK_REFERENCE_AXIS[Link.LEFT_FOREARM]
    angles = np.linspace(-0.05, 0.05, 201)  # radians either side of straight down, two planes
    for plane in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0.6, 0.8, 0])):
        v = np.sin(angles)[:, None] * plane + np.cos(angles)[:, None] * np.array([0, 0, -1.0])
        q = quat.from_two_vectors(ref, v)
        step = quat.angle_between(q[1:], q[:-1])
        dir_step = angles[1] - angles[0]
        assert step.max() < 1.01 * dir_step
    # The paper's +z reference jumps there: the reason for per-link references.
    v = np.array([[1e-4, 0, -1.0], [0, 1e-4, -1.0]])  # two directions 1e-4 rad apart
    q_paper = quat.from_two_vectors(UP, v)
    assert quat.angle_between(q_paper[0], q_paper[1]) > 3.0  # ... and a rotation of pi between them

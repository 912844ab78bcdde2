import itertools
from dataclasses import replace

import numpy as np
import pytest

from skelfuse.fusion import kinematics
from skelfuse.fusion.fuser import EXTRAPOLATED, CameraModel, Fuser, _agreeing
from skelfuse.fusion.lengths import PRIOR_LENGTHS_M
from skelfuse.fusion.params import IMPROVED, PAPER
from skelfuse.geometry import quaternion, transforms
from skelfuse.observation import Observation, fused_to_dict
from skelfuse.safety.chain import measured_speed
from skelfuse.sim.body import PersonShape, pose
from skelfuse.skeleton import TRACKED_JOINTS, Joint, Link, derive_joints

SHAPE = PersonShape()
_TR = list(TRACKED_JOINTS)


def cameras(n):
    out = []
    for i in range(n):
        a = -0.6 + 1.2 * i / max(n - 1, 1)
        pos = np.array([1.8 * np.sin(a), 1.1 - 1.8 * np.cos(a), 1.5])
        out.append(CameraModel(f"cam{i}", transforms.look_at(pos, np.array([0.0, 1.1, 1.1]))))
    return out


def truth_at(t):
    """A person waving the right arm slowly in front of the cameras."""
    target = np.array([-0.35 + 0.1 * np.sin(0.8 * t), 0.65, 1.2 + 0.1 * np.cos(0.8 * t)])
    return pose(SHAPE, np.array([0.0, 1.1]), -np.pi / 2, right_target=target)[: len(Joint)]


def recording(cams, seconds=12.0, seed=0, occlude=True, noise=0.01, rate=30.0, truth=truth_at):
    """Per camera frame: the tracked joints of ``truth`` + noise; each camera in turn has
    its right arm replaced by the occluder's surface 0.35 m nearer the camera for one
    second in two."""
    rng = np.random.default_rng(seed)
    obs, truths = [], []
    for k in range(int(seconds * rate)):
        for ci, cam in enumerate(cams):
            t = k / rate + 0.005 * ci
            w = truth(t)
            T = transforms.invert(cam.to_world)
            c = transforms.apply(T, w)
            j = np.full_like(c, np.nan)
            j[_TR] = c[_TR] + rng.normal(0.0, noise, (len(_TR), 3))
            if occlude and int(t) % len(cams) == ci and t > 4.0:
                for jj in (Joint.RIGHT_ELBOW, Joint.RIGHT_WRIST):
                    j[jj] -= 0.35 * c[jj] / np.linalg.norm(c[jj])
            obs.append(Observation(t, cam.name, j))
            truths.append(w)
    return obs, truths


def errors(params, cams, obs, truths, joint=Joint.RIGHT_WRIST):
    f = Fuser(cams, params)
    fused, single = [], {c.name: [] for c in cams}
    last = {c.name: None for c in cams}
    for o, w in zip(obs, truths, strict=True):
        out = f.push(o)
        cam = next(c for c in cams if c.name == o.camera)
        last[o.camera] = transforms.apply(cam.to_world, o.joints[joint])
        if o.t < 5.0 or not out.valid:
            continue
        fused.append(np.linalg.norm(out.joints[joint] - w[joint]))
        for n, p in last.items():
            if p is not None:
                single[n].append(np.linalg.norm(p - w[joint]))
    return np.array(fused), {n: np.array(v) for n, v in single.items()}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fusion_beats_every_single_camera_under_occlusion(seed):
    cams = cameras(2)
    obs, truths = recording(cams, seed=seed)
    fused, single = errors(IMPROVED, cams, obs, truths)
    assert fused.size > 100
    for name, e in single.items():
        assert fused.mean() < e.mean(), name
        assert fused.std() < e.std(), name


def test_paper_mode_fuses_and_names_its_sources():
    cams = cameras(2)
    obs, _truths = recording(cams, seconds=8.0)
    f = Fuser(cams, PAPER)
    outs = [f.push(o) for o in obs]
    assert not outs[0].valid  # nothing is invented before the lengths are captured
    valid = [o for o in outs if o.valid]
    assert len(valid) > 0.8 * len(outs)
    assert {s for o in valid for s in o.sources} <= {"cam0", "cam1", EXTRAPOLATED}
    assert valid[-1].root_source in ("cam0", "cam1")


def test_replay_is_exact():
    cams = cameras(3)
    obs, _ = recording(cams, seconds=4.0, seed=5)
    a = [Fuser(cams, IMPROVED).push(o) for o in obs[:1]]
    f1, f2 = Fuser(cams, IMPROVED), Fuser(cams, IMPROVED)
    for o in obs:
        x, y = f1.push(o), f2.push(o)
        assert x.valid == y.valid
        assert x.sources == y.sources
        np.testing.assert_array_equal(x.joints, y.joints)
    assert a


@pytest.mark.parametrize("n", [1, 3, 5, 8])
def test_any_number_of_cameras(n):
    cams = cameras(n)
    obs, truths = recording(cams, seconds=7.0, occlude=False)
    fused, _ = errors(IMPROVED, cams, obs, truths)
    assert fused.size > 0
    assert fused.mean() < 0.05


def test_a_stale_camera_is_not_used():
    cams = cameras(2)
    obs, _ = recording(cams, seconds=6.0, occlude=False)
    f = Fuser(cams, PAPER)
    cut = 4.0
    for o in obs:
        if o.camera == "cam1" and o.t > cut:
            continue  # cam1 stops delivering
        out = f.push(o)
        if out.valid and o.t > cut + PAPER.staleness_s + 1.0 / PAPER.tick_hz:
            assert "cam1" not in out.sources
            assert out.root_source != "cam1"


def test_everything_stale_is_not_valid_and_a_lost_person_is_captured_again():
    cams = cameras(2)
    obs, _ = recording(cams, seconds=4.0, occlude=False)
    f = Fuser(cams, IMPROVED)
    for o in obs:
        out = f.push(o)
    assert out.valid
    lengths = out.lengths.copy()
    # one camera returns after 3 s away, seeing someone else (longer forearms)
    later = obs[-1].t + 3.0
    o = obs[-2]
    j = o.joints.copy()
    out = f.push(Observation(later, o.camera, j))
    assert not out.valid
    assert f.lengths is None  # forgotten: to be captured again (the prior stands in)
    np.testing.assert_array_equal(out.lengths, PRIOR_LENGTHS_M)
    assert np.isfinite(lengths).all()
    assert not np.allclose(lengths, PRIOR_LENGTHS_M)


def test_axis_tip_gate_rejects_an_upright_spine_and_vector_part_does_not():
    cams = cameras(1)
    obs, _ = recording(cams, seconds=6.0, occlude=False, noise=0.01)
    counts = {}
    for gate in ("axis_tip", "vector_part"):
        f = Fuser(cams, replace(PAPER, axis_gate=gate))
        outs = [f.push(o) for o in obs]
        valid = [o for o in outs if o.valid]
        counts[gate] = np.mean([o.sources[Link.SPINE] == EXTRAPOLATED for o in valid])
    assert counts["axis_tip"] > 0.3
    assert counts["vector_part"] < 0.05


def test_unknown_camera_and_time_going_back_are_refused():
    cams = cameras(2)
    f = Fuser(cams, PAPER)
    j = np.zeros((len(Joint), 3))
    f.push(Observation(1.0, "cam0", j))
    with pytest.raises(ValueError, match="unknown camera 'nope'"):
        f.push(Observation(1.1, "nope", j))
    with pytest.raises(ValueError, match="back in time"):
        f.push(Observation(0.5, "cam0", j))


def _flick_recording(cams, rate=30.0):
    """Slow waving, then from 3 s to 4 s the right hand circles at 25 rad/s (about 7 m/s):
    the forearm turns faster than the paper's 20 rad/s rate gate."""
    obs, fast = [], []
    centre = np.array([-0.35, 0.6, 1.2])
    for k in range(int(5.0 * rate)):
        for ci, cam in enumerate(cams):
            t = k / rate + 0.005 * ci
            if 3.0 <= t < 4.0:
                a = 25.0 * (t - 3.0)
                target = centre + 0.28 * np.array([np.cos(a), 0.0, np.sin(a)])
                w = pose(SHAPE, np.array([0.0, 1.1]), -np.pi / 2, right_target=target)
                w = w[: len(Joint)]
            else:
                w = truth_at(t)
            c = transforms.apply(transforms.invert(cam.to_world), w)
            j = np.full_like(c, np.nan)
            j[_TR] = c[_TR]
            obs.append(Observation(t, cam.name, j))
            fast.append(3.1 <= t < 4.0)
    return obs, fast


def _forearm_extrapolated(params, cams) -> float:
    obs, fast = _flick_recording(cams)
    f = Fuser(cams, params)
    outs = [f.push(o) for o in obs]
    during = [o for o, is_fast in zip(outs, fast, strict=True) if is_fast and o.valid]
    assert during
    return float(np.mean([o.sources[Link.RIGHT_FOREARM] == EXTRAPOLATED for o in during]))


def test_fast_motion_two_cameras_agree_on_passes_the_rate_gates():
    two = cameras(2)
    alone = _forearm_extrapolated(replace(IMPROVED, agree_angle_rad=0.0), two)
    agreed = _forearm_extrapolated(IMPROVED, two)
    assert alone > 0.1  # the paper's gates take the fast forearm for an outlier
    assert agreed < 0.6 * alone  # seen alike by both cameras: measured more often
    # one camera has nobody to agree with: its fast forearm stays gated
    assert _forearm_extrapolated(IMPROVED, cameras(1)) > 0.1


def test_two_cameras_agree_on_a_link_and_a_swap_or_an_unseen_link_agrees_with_none():
    def about_x(angle):
        return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])

    q = np.stack([about_x(1.0), about_x(1.2)])[:, None]  # (2 cameras, 1 link, 4): 0.2 rad
    assert _agreeing(q, 0.3).all()
    assert not _agreeing(q, 0.1).any()
    assert _agreeing(-q, 0.3).all()  # q ~ -q
    swapped = q.copy()
    swapped[1, 0] = quaternion.normalize(np.array([0.0, 0.0, 1.0, 0.0]))
    assert not _agreeing(swapped, 0.3).any()  # one camera's swap: nobody agrees
    unseen = q.copy()
    unseen[1] = np.nan
    assert not _agreeing(unseen, 0.3).any()


def _tilted(w: np.ndarray, degrees: float) -> np.ndarray:
    """The upper body turned about the pelvis by ``degrees`` around the world x axis."""
    a = np.radians(degrees)
    rotation_x = np.array(
        [[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]]
    )
    pelvis = 0.5 * (w[Joint.LEFT_HIP] + w[Joint.RIGHT_HIP])
    out = w.copy()
    upper = [j for j in TRACKED_JOINTS if j not in (Joint.LEFT_HIP, Joint.RIGHT_HIP)]
    out[upper] = (w[upper] - pelvis) @ rotation_x.T + pelvis
    return out


def _spine_error_when_one_camera_goes_wild(params) -> float:
    """cam0 misreads the torso (30 deg off) from 3 s on while cam1 reads it right; at 5 s
    cam1 loses the upper body for two frames and cam0's misreading grows to 80 deg (50 deg
    between its own frames). The fused spine's worst error meanwhile."""
    cams = cameras(2)
    f = Fuser(cams, params)
    worst = 0.0
    for k in range(int(5.5 * 30)):
        for ci, cam in enumerate(cams):
            t = k / 30.0 + 0.005 * ci
            w = truth_at(t)
            seen = w.copy()
            if ci == 0 and t >= 3.0:
                seen = _tilted(w, 80.0 if 5.0 <= t < 5.06 else 30.0)
            c = transforms.apply(transforms.invert(cam.to_world), seen)
            j = np.full_like(c, np.nan)
            j[_TR] = c[_TR]
            if ci == 1 and 5.0 <= t < 5.06:
                j[[jj for jj in _TR if jj not in (Joint.LEFT_HIP, Joint.RIGHT_HIP)]] = np.nan
            out = f.push(Observation(t, cam.name, j))
            if out.valid and 5.0 <= t < 5.06:
                q_true, _ = kinematics.inverse(derive_joints(w))
                err = quaternion.angle_between(out.q[Link.SPINE], q_true[Link.SPINE])
                worst = max(worst, float(np.degrees(err)))
    return worst


def test_one_cameras_wild_torso_cannot_yank_the_fused_spine():
    off = replace(IMPROVED, fused_rate_rad_s=0.0)
    assert _spine_error_when_one_camera_goes_wild(off) > 40
    assert _spine_error_when_one_camera_goes_wild(IMPROVED) < 20


def test_a_person_gone_from_every_view_is_not_extrapolated_on():
    """Both cameras stream on but see nobody from 4 s: improved stops vouching for a
    skeleton after max_extrapolation_s; paper extrapolates until lost_timeout_s."""
    cams = cameras(2)
    obs, _ = recording(cams, seconds=6.0, occlude=False)
    gone = [
        o if o.t < 4.0 else Observation(o.t, o.camera, np.full_like(o.joints, np.nan)) for o in obs
    ]
    for params, last_valid in ((IMPROVED, 4.0 + IMPROVED.max_extrapolation_s), (PAPER, 6.0)):
        f = Fuser(cams, params)
        valid_until = max(o.t for o in gone if f.push(o).valid)
        assert valid_until <= last_valid + 2.0 / params.tick_hz, params.mode
        assert valid_until > last_valid - 0.1, params.mode


def _worst_after_one_camera_goes_wrong(
    params, corrupt, seconds=7.0, vouched_only: bool = False
) -> float:
    """Both cameras see the person well for 3 s; then cam1 sees nobody and cam0 reports
    ``corrupt(camera-frame joints)`` -> (joints, confidence). The worst valid fused joint
    error after that (0 when no valid frame); ``vouched_only``: of the joints the frame
    vouches for."""
    cams = cameras(2)
    f = Fuser(cams, params)
    worst = 0.0
    for k in range(int(seconds * 30)):
        for ci, cam in enumerate(cams):
            t = k / 30.0 + 0.005 * ci
            w = truth_at(t)
            c = transforms.apply(transforms.invert(cam.to_world), w)
            j = np.full_like(c, np.nan)
            j[_TR] = c[_TR]
            conf = np.where(np.isfinite(j[:, 0]), 0.9, np.nan)
            if t >= 3.0:
                j, conf = corrupt(j, conf) if ci == 0 else (np.full_like(j, np.nan), None)
            out = f.push(Observation(t, cam.name, j, confidence=conf))
            if out.valid and t >= 3.0:
                e = np.linalg.norm(out.joints - w, axis=1)
                if vouched_only:
                    e = np.where(out.vouched(), e, 0.0)
                worst = max(worst, float(np.nanmax(e)))
    return worst


def _worst_vouched_after_one_camera_goes_wrong(params, corrupt) -> float:
    return _worst_after_one_camera_goes_wrong(params, corrupt, vouched_only=True)


def _shifted_back(j: np.ndarray, metres: float = 2.0) -> np.ndarray:
    """Every joint moved ``metres`` along the pelvis's ray (a model-3D skeleton anchored on
    the background): lengths and link directions stay, the position is wrong."""
    pelvis = 0.5 * (j[Joint.LEFT_HIP] + j[Joint.RIGHT_HIP])
    return j + metres * pelvis / np.linalg.norm(pelvis)


def test_a_hip_that_read_the_background_places_neither_the_root_nor_the_hips():
    """The hips 2.5 m apart, or a trunk 1.25 m too long: either check alone keeps the
    camera's pelvis, spine and hips out."""

    def left_hip_on_the_wall(j, conf):
        j = j.copy()
        j[Joint.LEFT_HIP] += 2.5 * j[Joint.LEFT_HIP] / np.linalg.norm(j[Joint.LEFT_HIP])
        return j, conf

    neither = replace(IMPROVED, max_hip_width_m=0.0, trunk_length_check=False)
    assert _worst_after_one_camera_goes_wrong(neither, left_hip_on_the_wall) > 1.0
    for one in (
        replace(IMPROVED, max_hip_width_m=0.0),
        replace(IMPROVED, trunk_length_check=False),
    ):
        assert _worst_after_one_camera_goes_wrong(one, left_hip_on_the_wall) < 0.3


def test_a_lone_cameras_doubtful_skeleton_is_never_placed():
    """All joints doubtful (hidden, reported beside the occluder) and 2 m off: once the
    root jump gate's timeout passes they would place the root; improved never lets them."""

    def doubtful_and_shifted(j, conf):
        return _shifted_back(j), np.where(np.isfinite(conf), 0.3, np.nan)

    neither = replace(IMPROVED, root_sure_joints_only=False, links_sure_only=False)
    assert _worst_after_one_camera_goes_wrong(neither, doubtful_and_shifted) > 1.5
    # either guard alone: doubtful joints neither vote for the root nor measure links
    for one in (
        replace(neither, root_sure_joints_only=True),
        replace(neither, links_sure_only=True),
    ):
        assert _worst_after_one_camera_goes_wrong(one, doubtful_and_shifted) < 0.5


def test_one_surely_seen_wrist_does_not_place_a_hidden_person():
    def only_the_wrist_sure(j, conf):
        conf = np.where(np.isfinite(conf), 0.3, np.nan)
        conf[Joint.RIGHT_WRIST] = 0.9
        return _shifted_back(j), conf

    neither = replace(IMPROVED, root_torso_votes=0, links_sure_only=False)
    assert _worst_after_one_camera_goes_wrong(neither, only_the_wrist_sure) > 1.5
    # the wrist's chain measured from doubtful joints, but no torso vote: no root
    torso_only = replace(IMPROVED, links_sure_only=False)
    assert _worst_after_one_camera_goes_wrong(torso_only, only_the_wrist_sure) < 0.5
    assert _worst_after_one_camera_goes_wrong(IMPROVED, only_the_wrist_sure) < 0.5


def test_the_frame_says_when_its_root_was_last_measured():
    """An extrapolated root is as old as its last measurement, however fresh the frame:
    the safety margin's data age runs from there."""
    cams = cameras(2)
    obs, _ = recording(cams, seconds=5.0, occlude=False)
    f = Fuser(cams, IMPROVED)
    for o in obs:
        out = f.push(o if o.t < 4.0 else Observation(o.t, o.camera, np.full_like(o.joints, np.nan)))
        if out.valid:
            assert out.t - out.root_t <= IMPROVED.max_extrapolation_s + 2.0 / IMPROVED.tick_hz
        if o.t < 4.0 and out.valid:
            assert out.t - out.root_t < 2.0 / IMPROVED.tick_hz


def test_reach_bounds_follow_the_chain_from_the_first_stale_link():
    lengths = np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25])
    anchor, radius = kinematics.reach_bounds(np.zeros(len(Link), dtype=bool), lengths)
    np.testing.assert_array_equal(anchor, np.arange(len(Joint)))
    np.testing.assert_array_equal(radius, 0.0)
    stale = np.zeros(len(Link), dtype=bool)
    stale[[Link.NECK, Link.LEFT_FOREARM]] = True
    anchor, radius = kinematics.reach_bounds(stale, lengths)
    for j in (Joint.PELVIS, Joint.SPINE, Joint.LEFT_HIP, Joint.RIGHT_HIP):
        assert (anchor[j], radius[j]) == (j, 0.0)
    for j, r in (
        (Joint.SHOULDER_MID, 0.1),
        (Joint.LEFT_SHOULDER, 0.3),
        (Joint.LEFT_ELBOW, 0.6),
        (Joint.LEFT_WRIST, 0.85),  # the stale forearm below the stale neck: one chain
        (Joint.RIGHT_WRIST, 0.85),
    ):
        assert anchor[j] == Joint.SPINE
        assert radius[j] == pytest.approx(r)


def test_a_link_extrapolated_too_long_only_bounds_the_joints_beyond_it():
    """The left arm hidden from both cameras for 1.5 s: within max_extrapolation_s the
    fused frame vouches for the extrapolated elbow and wrist; after it they are left out of
    the output and bounded by the arm's length round the shoulder, which holds the truth.
    Paper mode extrapolates on and vouches for every joint."""
    cams = cameras(2)
    obs, truths = recording(cams, seconds=6.0, occlude=False)
    arm = [Joint.LEFT_ELBOW, Joint.LEFT_WRIST]
    hidden = []
    for o in obs:
        if 3.0 <= o.t < 4.5:
            j = o.joints.copy()
            j[arm] = np.nan
            o = Observation(o.t, o.camera, j)
        hidden.append(o)
    f = Fuser(cams, IMPROVED)
    vouched_at: dict[float, bool] = {}
    for o, w in zip(hidden, truths, strict=True):
        frame = f.push(o)
        if not (frame.valid and 3.0 <= o.t < 4.5):
            continue
        v = frame.vouched()
        assert v[[Joint.PELVIS, Joint.SHOULDER_MID, Joint.RIGHT_WRIST, Joint.LEFT_SHOULDER]].all()
        vouched_at[o.t] = bool(v[arm].any())
        out = fused_to_dict(frame)
        assert ("left_wrist" in out["joints"]) == v[Joint.LEFT_WRIST]
        if not v[Joint.LEFT_WRIST]:
            anchor, radius = frame.reach()
            assert anchor[Joint.LEFT_WRIST] == Joint.LEFT_SHOULDER
            upper_fore = frame.lengths[[Link.LEFT_UPPER_ARM, Link.LEFT_FOREARM]].sum()
            assert radius[Joint.LEFT_WRIST] == pytest.approx(upper_fore)
            d = np.linalg.norm(w[Joint.LEFT_WRIST] - frame.joints[Joint.LEFT_SHOULDER])
            assert d <= radius[Joint.LEFT_WRIST] + 0.05
    limit = 3.0 + IMPROVED.max_extrapolation_s
    assert all(vouched_at[t] for t in vouched_at if t < limit - 0.05)
    assert not any(vouched_at[t] for t in vouched_at if t > limit + 2.0 / IMPROVED.tick_hz)
    f = Fuser(cams, PAPER)
    frames = [f.push(o) for o in hidden]
    assert all(fr.vouched()[arm].all() for fr in frames if fr.valid and 3.0 <= fr.t < 4.5)


def test_a_shoulder_that_read_the_background_does_not_tilt_the_trunk():
    """One camera alone; its left shoulder, doubtful, read the wall 1 m behind: the
    shoulder midpoint derived from it (sure on the mean of the two shoulders) would tilt
    the trunk by half a metre; the shoulder width gate keeps it out."""

    frames = [0]

    def left_shoulder_on_the_wall(j, conf):
        """Shoulders unseen for half a second (the trunk goes unmeasured), then the left one
        where it puts the midpoint 60 degrees round the pelvis: a trunk of the right
        length, tilted."""
        j, conf = j.copy(), conf.copy()
        frames[0] += 1
        sh = [Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]
        if frames[0] <= 15:
            j[sh] = np.nan
            return j, conf
        pelvis = 0.5 * (j[Joint.LEFT_HIP] + j[Joint.RIGHT_HIP])
        mid = 0.5 * (j[Joint.LEFT_SHOULDER] + j[Joint.RIGHT_SHOULDER])
        c, s = np.cos(np.pi / 3), np.sin(np.pi / 3)
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # about camera x
        j[Joint.LEFT_SHOULDER] = 2.0 * (pelvis + tilt @ (mid - pelvis)) - j[Joint.RIGHT_SHOULDER]
        conf[Joint.LEFT_SHOULDER] = 0.35
        return j, conf

    without = replace(IMPROVED, shoulder_width_gate=0.0)
    assert _worst_vouched_after_one_camera_goes_wrong(without, left_shoulder_on_the_wall) > 0.35
    frames[0] = 0
    assert _worst_vouched_after_one_camera_goes_wrong(IMPROVED, left_shoulder_on_the_wall) < 0.2


def _worst_right_wrist_after_both_cameras_swap(params) -> float:
    """The right arm raised, the left hanging; both cameras report left and right swapped
    (OpenPose's bottom-up error) for three frames, one a frame after the other: the two
    agree on the left arm as the right one. The worst fused right-wrist error after."""
    cams = cameras(2)
    obs, truths = recording(cams, seconds=7.0, occlude=False)
    mirror = np.arange(len(Joint))
    for a, b in (
        (Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER),
        (Joint.LEFT_ELBOW, Joint.RIGHT_ELBOW),
        (Joint.LEFT_WRIST, Joint.RIGHT_WRIST),
        (Joint.LEFT_HIP, Joint.RIGHT_HIP),
    ):
        mirror[a], mirror[b] = b, a
    f = Fuser(cams, params)
    worst = 0.0
    for o, w in zip(obs, truths, strict=True):
        ci = int(o.camera[-1])
        if 5.0 + ci / 30.0 <= o.t < 5.0 + (ci + 3) / 30.0:
            o = Observation(o.t, o.camera, o.joints[mirror])
        out = f.push(o)
        if out.valid and o.t >= 5.0:
            worst = max(
                worst, float(np.linalg.norm(out.joints[Joint.RIGHT_WRIST] - w[Joint.RIGHT_WRIST]))
            )
    return worst


def test_two_cameras_swapping_left_and_right_do_not_pull_the_arm_over():
    assert _worst_right_wrist_after_both_cameras_swap(replace(IMPROVED, mirror_gate=False)) > 0.3
    assert _worst_right_wrist_after_both_cameras_swap(IMPROVED) < 0.15


# --- radii (issue "availability") ---------------------------------------------------------
def test_a_person_is_placed_at_once_on_prior_lengths_and_their_radii_shrink_once_captured():
    cams = cameras(2)
    obs, truths = recording(cams, seconds=4.0, occlude=False)
    f = Fuser(cams, IMPROVED)
    before, after = [], []
    first_valid = None
    for o, w in zip(obs, truths, strict=True):
        out = f.push(o)
        if not out.valid:
            continue
        first_valid = o.t if first_valid is None else first_valid
        r = out.radius()
        err = np.linalg.norm(out.joints - w, axis=1)
        vouched = out.vouched() & np.isfinite(w).all(axis=1)
        assert (err[vouched] <= r[vouched]).all()  # every joint within its radius
        (before if f.lengths is None else after).append(r[Joint.RIGHT_WRIST])
    assert first_valid is not None
    assert first_valid < 0.3  # placed within a few frames
    assert before  # placed on the prior,
    assert after  # then captured
    assert np.median(after) < np.median(before) - 0.1  # the prior's spread is gone
    params = replace(IMPROVED, prior_lengths=False)
    g = Fuser(cams, params)
    first = next(o.t for o in obs if g.push(o).valid)
    assert first > first_valid + 0.3  # without the prior: only after the capture


def test_a_joints_radius_grows_while_its_links_are_extrapolated():
    """The right wrist hidden from both cameras for 0.15 s: its data stays as old as its
    last measurement and its radius grows by 2 m/s x that age; the left wrist's data stays
    fresh; once seen again the right wrist's radius is back down."""
    cams = cameras(2)
    obs, _ = recording(cams, seconds=6.0, occlude=False)
    f = Fuser(cams, IMPROVED)
    rows = []
    for o in obs:
        if 5.0 <= o.t < 5.15:
            j = o.joints.copy()
            j[Joint.RIGHT_WRIST] = np.nan
            o = Observation(o.t, o.camera, j)
        out = f.push(o)
        if out.t < 4.9 or not out.valid:
            continue
        assert out.joint_err is not None
        assert out.joint_t is not None
        grown = out.radius() - out.joint_err
        np.testing.assert_allclose(grown, 2.0 * np.maximum(out.t - out.joint_t, 0.0))
        rows.append(
            (
                out.t,
                out.joint_t[Joint.RIGHT_WRIST],
                out.joint_t[Joint.LEFT_WRIST],
                out.radius()[Joint.RIGHT_WRIST],
            )
        )
    g = np.array(rows)
    hidden = g[(g[:, 0] > 5.1) & (g[:, 0] < 5.15)]
    assert len(hidden) > 0
    assert (hidden[:, 1] < 5.0).all()  # the right wrist's data: from before it was hidden
    assert (hidden[:, 0] - hidden[:, 2] < 0.05).all()  # the left wrist's: fresh
    still = g[g[:, 0] < 5.0]
    later = g[g[:, 0] > 5.5]
    assert hidden[:, 3].min() > np.median(still[:, 3]) + 0.15
    assert later[:, 3].max() < hidden[:, 3].min()


def test_a_torso_radius_reaches_a_camera_that_sees_the_pelvis_elsewhere():
    cams = cameras(2)
    obs, _ = recording(cams, seconds=4.0, occlude=False)
    f = Fuser(cams, IMPROVED)
    for o in obs:
        out = f.push(o)
    fused = out.joints[Joint.PELVIS]
    assert out.radius()[Joint.PELVIS] < 0.3
    # the next frame of one camera sees the pelvis 0.3 m off (within the joint gates)
    o = obs[-2]
    T = transforms.invert(next(c for c in cams if c.name == o.camera).to_world)
    j = o.joints.copy()
    shift = transforms.apply(T, fused + np.array([0.0, 0.0, 0.2])) - transforms.apply(T, fused)
    for hip in (Joint.LEFT_HIP, Joint.RIGHT_HIP):
        j[hip] = j[hip] + shift
    out = f.push(Observation(o.t + 1 / 30, o.camera, j))
    _, _, view, _ = f.error_parts()
    assert view[Joint.PELVIS] >= 0.14  # reaches that camera's pelvis and its own error
    assert out.joint_err is not None
    assert out.joint_err[Joint.PELVIS] >= view[Joint.PELVIS]


def _measured_share_with_an_elbow_on_the_wall_every_other_frame(params) -> float:
    """One camera; from 4 s on, every other frame reads the left elbow on the wall 1 m
    behind it (the pixel just off the arm). The share of ticks after that in which the
    left forearm is measured, not extrapolated."""
    cams = cameras(1)
    obs, _ = recording(cams, seconds=7.0, occlude=False)
    f = Fuser(cams, params)
    measured = []
    for k, o in enumerate(obs):
        if o.t >= 4.0 and k % 2:
            j = o.joints.copy()
            elbow = j[Joint.LEFT_ELBOW]
            j[Joint.LEFT_ELBOW] = elbow + 1.0 * elbow / np.linalg.norm(elbow)
            o = Observation(o.t, o.camera, j)
        out = f.push(o)
        if o.t >= 4.5 and out.valid:
            measured.append(out.sources[Link.LEFT_FOREARM] != EXTRAPOLATED)
    return float(np.mean(measured)) if measured else 0.0


def test_one_bad_frame_fails_the_rate_gates_alone():
    """Compared only with the frame before, a good frame after a bad one fails the rate
    gates too, so a link that one camera misreads every other frame is never measured;
    compared also with the camera's last frame that passed, every good frame passes."""
    before = _measured_share_with_an_elbow_on_the_wall_every_other_frame(
        replace(IMPROVED, rates_from_accepted=False)
    )
    after = _measured_share_with_an_elbow_on_the_wall_every_other_frame(IMPROVED)
    assert before < 0.1
    assert after > 0.4


def walking_at(speed_m_s):
    """A person walking sideways across the cameras' views at ``speed_m_s``."""

    def truth(t):
        at = np.array([-1.0 + speed_m_s * t, 1.1])
        return pose(SHAPE, at, -np.pi / 2)[: len(Joint)]

    return truth


def _scales(cams, obs):
    """Per valid fused frame: its time, the radius scale used and the frame."""
    f = Fuser(cams, IMPROVED)
    out = []
    for o in obs:
        frame = f.push(o)
        if frame.valid:
            out.append((o.t, f.error_parts()[3], frame))
    return out


def test_the_radius_scale_follows_the_skeletons_pace():
    """Waving slowly: the full scale until the pace is known (a baseline of 0.2 s), then
    the slow one, every true joint still within its radius; walking at 1.3 m/s: the full
    scale throughout; at 0.7 m/s: between the two."""
    cams = cameras(2)
    obs, truths = recording(cams, seconds=3.0, occlude=False)
    slow = _scales(cams, obs)
    assert slow[0][1] == IMPROVED.radius_scale  # not known yet
    late = [s for t, s, _ in slow if t > 1.5]
    assert late
    assert all(s == IMPROVED.radius_scale_slow for s in late)
    assert IMPROVED.radius_scale_slow < IMPROVED.radius_scale
    at = {o.t: w for o, w in zip(obs, truths, strict=True)}
    for t, _, frame in slow:
        err = np.linalg.norm(frame.joints - at[t], axis=1)
        assert (err[frame.vouched()] <= frame.radius()[frame.vouched()]).all()
    for speed, lo, hi in ((1.3, IMPROVED.radius_scale, IMPROVED.radius_scale), (0.7, 1.1, 2.7)):
        obs, _ = recording(cams, seconds=1.5, occlude=False, truth=walking_at(speed))
        walk = [s for t, s, _ in _scales(cams, obs) if t > 1.0]
        assert walk
        assert all(lo <= s <= hi for s in walk), (speed, walk)


def test_a_still_persons_measured_speed_is_not_its_jitter():
    """S_p uses a person's measured speed where it exceeds ISO 13855's: measured over 0.2 s,
    a still person's jitter (2 cm per camera) stays far below it, while frame to frame
    the same fused joints read as fast as a walk; a person walking at 2.5 m/s measures
    about that."""
    cams = cameras(2)
    still_truth = lambda t: truth_at(0.0)  # noqa: E731
    obs, _ = recording(cams, seconds=3.0, occlude=False, noise=0.02, truth=still_truth)
    still = [(t, frame) for t, _, frame in _scales(cams, obs) if t > 1.0]
    measured = [measured_speed(frame) for _, frame in still]
    jitter = [
        np.nanmax(np.linalg.norm(b.joints - a.joints, axis=1)) / (tb - ta)
        for (ta, a), (tb, b) in itertools.pairwise(still)
        if b.joints is not a.joints
    ]
    assert max(measured) < 0.5
    assert max(jitter) > 1.2
    obs, _ = recording(cams, seconds=1.5, occlude=False, truth=walking_at(2.5))
    running = [measured_speed(frame) for t, _, frame in _scales(cams, obs) if t > 1.0]
    assert running
    assert all(2.0 < v < 3.0 for v in running), running

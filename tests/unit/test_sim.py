import threading
import time
from pathlib import Path

import numpy as np
import pytest

from skelfuse.config import load_config
from skelfuse.errors import InputError
from skelfuse.geometry.transforms import look_at
from skelfuse.lifting import Intrinsics
from skelfuse.sim import bvh, robot, tasks
from skelfuse.sim.body import two_bone_ik
from skelfuse.sim.cell import SimCell, simulate
from skelfuse.sim.raycast import DepthNoise, RayCastDepth, ray_capsules
from skelfuse.skeleton import Joint
from skelfuse.sources.composite import open_sources
from skelfuse.sources.sim import SimSource

K = Intrinsics(640, 480, 460.0, 460.0, 319.5, 239.5)


def test_robot_kinematics_reproduce_table2():
    for pos, joints in robot.TABLE2_JOINTS.items():
        tip = robot.tool_tip(np.array(joints), np.zeros(3)) * 100
        printed = np.array(robot.TABLE2_POSITIONS_CM[pos])
        if pos in (4, 6):
            printed[0] = -printed[0]  # the printed x of positions 4 and 6 has the wrong sign
        assert np.linalg.norm(tip - printed) < 0.6, pos


def test_ray_capsule_distance_matches_a_sphere_and_a_cylinder():
    o = np.zeros(3)
    dz = np.sqrt(1 - 0.09)
    d = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, dz], [1.0, 0.0, 0.0]])
    a = np.array([[0.0, 0.0, 2.0], [-1.0, 0.0, 3.0]])  # a sphere; a horizontal bar at z = 3
    b = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 3.0]])
    r = np.array([0.5, 0.2])
    t = ray_capsules(o, d, a, b, r)
    assert abs(t[0] - 1.5) < 1e-12
    # ray 2 passes 0.6 m from the sphere's centre and meets the bar's side: dz t = 3 - 0.2
    assert abs(t[1] - 2.8 / dz) < 1e-9
    assert np.isinf(t[2])


def test_depth_noise_is_shared_by_pixel_and_seeded():
    to_world = look_at(np.array([0.0, -2.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    caps = (np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, 1.5]]), np.array([0.3]))
    planes = (np.array([[0.0, 0.0, 1.0]]), np.array([0.0]))
    v1 = RayCastDepth(K, to_world, caps, planes, DepthNoise(), key=7)
    v2 = RayCastDepth(K, to_world, caps, planes, DepthNoise(), key=7)
    u = np.array([320, 321, 322, 320])
    vv = np.array([240, 240, 240, 240])
    a = v1.sample(u, vv)
    np.testing.assert_array_equal(a, v2.sample(u[::-1], vv)[::-1])
    assert a[0] == a[3]
    assert v1.rays_cast == 3
    ok = a > 0
    assert np.all(np.abs(a[ok] - 1.7) < 0.1)  # the capsule's near surface, 1.7 m away
    v3 = RayCastDepth(K, to_world, caps, planes, DepthNoise(), key=8)
    assert not np.array_equal(a, v3.sample(u, vv))


def test_two_bone_ik_reaches_the_target():
    s = np.array([0.0, 0.0, 1.4])
    t = np.array([0.2, -0.4, 1.2])
    e, w = two_bone_ik(s, t, 0.325, 0.255, np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(w, t, atol=1e-9)
    assert abs(np.linalg.norm(e - s) - 0.325) < 1e-9
    assert abs(np.linalg.norm(w - e) - 0.255) < 1e-9


def test_static_task_touches_every_target_with_both_wrists():
    m = tasks.static_task(touches_per_wrist=2, positions=(2, 7))
    held = m.evaluate
    assert set(m.position[held].tolist()) == {2, 7}
    assert set(m.test_wrist[held].tolist()) == {Joint.LEFT_WRIST, Joint.RIGHT_WRIST}
    idx = np.flatnonzero(held)
    w = m.body[idx, m.test_wrist[idx]]
    assert np.linalg.norm(w - m.target[idx], axis=1).max() < 0.02


def test_simulation_is_deterministic_and_reports_occlusion():
    m = tasks.static_task(touches_per_wrist=1, positions=(3,))
    cell = SimCell()
    a = simulate(m, cell, ["mediapipe_2d"], ["paper"], seed=3)[("mediapipe_2d", "paper")]
    b = simulate(m, cell, ["mediapipe_2d"], ["paper"], seed=3)[("mediapipe_2d", "paper")]
    assert len(a.observations) == len(b.observations) > 100
    for x, y in zip(a.observations[:200], b.observations[:200], strict=True):
        np.testing.assert_array_equal(x.joints, y.joints)
    times = {o.camera: [] for o in a.observations}
    for o in a.observations:
        times[o.camera].append(o.t)
    assert all(np.all(np.diff(t) > 0) for t in times.values())
    left = [
        o
        for o, s in zip(a.observations, a.sample, strict=True)
        if o.camera == "left" and m.evaluate[s]
    ]
    # Position 3 hides the wrist from the left camera: the tracker drops it or misplaces it.
    errs = []
    for o, s in zip(a.observations, a.sample, strict=True):
        if o.camera == "left" and m.evaluate[s]:
            wj = m.test_wrist[s]
            cam = cell.cameras[0].to_world
            p = o.joints[wj] @ cam[:3, :3].T + cam[:3, 3]
            errs.append(np.linalg.norm(p - m.target[s]) if np.all(np.isfinite(p)) else np.inf)
    assert len(left) > 10
    assert np.mean(np.array(errs) > 0.1) > 0.3


def test_bvh_parser_on_a_tiny_file():
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Arm
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
"""
    clip = bvh.parse(text, "tiny.bvh")
    np.testing.assert_allclose(clip.positions[0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(clip.positions[1, 1], [1, 3, 3], atol=1e-12)  # 90 deg about z
    with pytest.raises(InputError, match=r"tiny\.bvh"):
        bvh.parse(text.replace("Frames: 2", "Frames: 5"), "tiny.bvh")


def test_real_cmu_clip_has_plausible_body(mocap_dir: Path):
    clip = bvh.load(mocap_dir / "02_01.bvh")
    P = bvh.body_points(clip)
    assert P.shape == (343, 18, 3)
    upper_arm = np.linalg.norm(P[:, Joint.LEFT_ELBOW] - P[:, Joint.LEFT_SHOULDER], axis=1)
    assert np.ptp(upper_arm) < 1e-6
    assert 0.2 < upper_arm[0] < 0.4
    assert 1.0 < P[:, Joint.SHOULDER_MID, 2].mean() < 1.6  # shoulders at human height, z up
    walk = np.linalg.norm(np.diff(P[:, Joint.PELVIS, :2], axis=0), axis=1) / clip.frame_time_s
    assert 0.8 < np.median(walk) < 1.6  # the clip is a walk at about 1.2 m/s
    m = tasks.bvh_task(mocap_dir / "02_01.bvh")
    assert m.duration >= 10.0  # played forwards and back until long enough
    # its travel is taken out: a walk on the spot in front of the robot
    assert np.ptp(m.body[:, Joint.PELVIS, :2], axis=0).max() < 0.3
    wrist = np.linalg.norm(np.diff(m.body[:, Joint.LEFT_WRIST], axis=0), axis=1) * tasks.RATE_HZ
    assert np.median(wrist) > 0.2  # the arms still swing


def test_the_dynamic_task_steps_from_one_wrist_to_the_other_without_a_jump():
    """Between its halves the person steps over, no body point faster than a hand can go
    (the switch of wrists once jumped 44 m/s)."""
    m = tasks.dynamic_task(1, 1)
    speed = np.linalg.norm(np.diff(m.body, axis=0), axis=-1).max(axis=1) * tasks.RATE_HZ
    assert speed.max() < 5.0
    assert (m.test_wrist == Joint.LEFT_WRIST).any()
    assert (m.test_wrist == Joint.RIGHT_WRIST).any()


def test_several_people_are_listed_per_frame_hide_each_other_and_have_their_truth():
    """Two passers-by crossing behind the worker: people-form observations with the
    person's number as the camera's tracker id, everyone's truth per observation, and
    frames where a camera finds fewer people than there are (someone hidden)."""
    motion = tasks.dynamic_task(1, 1, seed=0).window(0, 6 * 60)
    others = [tasks.passer_by(k, motion.times.size) for k in (1, 2)]
    run = simulate(motion, SimCell(), ["mediapipe_2d"], ["improved"], others=others)
    run = run[("mediapipe_2d", "improved")]
    assert len(run.people_truth) == len(run.observations)
    counts = [len(o.people or ()) for o in run.observations]
    assert max(counts) == 3
    assert min(counts) < 3  # hidden or out of view now and then
    for obs, truth in zip(run.observations, run.people_truth, strict=True):
        assert obs.people is not None
        assert obs.persons == len(obs.people)
        assert {p.track for p in obs.people} <= {0, 1, 2}
        assert len(truth) == 3
        np.testing.assert_array_equal(truth[0], run.truth[run.observations.index(obs)])
    # the passers-by walk the other way from each other, 0.6 m apart
    a, b = others[0].body[:, Joint.PELVIS], others[1].body[:, Joint.PELVIS]
    assert np.allclose(b[:, 1] - a[:, 1], 0.6, atol=0.03)  # sway: 1 cm each
    assert np.sign(np.diff(a[:90, 0])).max() > 0 > np.sign(np.diff(b[:90, 0])).min()


def test_a_stopped_simulation_ends_at_the_next_camera_frame():
    """``simulate(stop=...)`` ends the run the first time ``stop`` says so (what was
    simulated is returned): the daemon's simulated source stops its render thread so, and a
    reload that restarts the sources no longer waits for a whole chunk to render."""
    motion = tasks.dynamic_task(1, 1, seed=0).window(0, 120)  # 2 s at 60 Hz
    asked = []

    def stop() -> bool:
        asked.append(True)
        return len(asked) > 10

    runs = simulate(motion, SimCell(), ["mediapipe_2d"], ["improved"], stop=stop)
    run = runs[("mediapipe_2d", "improved")]
    assert len(run.observations) == 10
    full = simulate(motion, SimCell(), ["mediapipe_2d"], ["improved"])
    assert len(full[("mediapipe_2d", "improved")].observations) > 100


def test_the_simulated_source_stops_without_waiting_for_its_render():
    """Stopped while its render thread is inside a chunk, the simulated cameras stop at once
    (they waited up to a second for the chunk before) and the render thread ends soon."""
    cfg = load_config(Path(__file__).parents[2] / "config" / "skelfuse.toml")
    source = SimSource(cfg)
    source.start()
    time.sleep(0.7)  # the first chunk delivered, the next being rendered
    t0 = time.monotonic()
    source.stop()
    took = time.monotonic() - t0
    assert took < 0.6, took
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(
        t.name == "sim-render" and t.is_alive() for t in threading.enumerate()
    ):
        time.sleep(0.05)
    assert not any(t.name == "sim-render" and t.is_alive() for t in threading.enumerate())


def test_the_simulated_cell_restarts_in_a_reload_without_holding_the_loop():
    """A reload that restarts the sources stops them on the daemon's loop: the simulated
    cameras (their delivery woken by the stop, not at its 0.1 s wait's end) and the
    sources' watcher (woken by the stop, not at its 0.2 s wait on a part) end at once;
    before, the two held the loop and its telegrams up to 0.3 s (197 ms measured)."""
    cfg = load_config(Path(__file__).parents[2] / "config" / "skelfuse.toml")
    took = []
    for _ in range(3):
        sources = open_sources(cfg, threading.Event())
        sources.start()
        # the first chunk being simulated, the delivery waiting for it (past the motion's
        # build, whose small numpy calls can keep another thread waiting 0.1-0.2 s)
        time.sleep(1.5)
        t0 = time.monotonic()
        sources.stop()
        took.append(time.monotonic() - t0)
    assert sorted(took)[1] < 0.05, took  # about 1 ms measured; 0.10-0.15 s before


def test_a_walking_person_strides_along_the_way_walked():
    """The benchmarks' truth: ankles swing ahead of and behind the hips along the walking
    direction (about 0.3 m at 1 m/s, opposite legs opposite), and stand below the hips
    when the person stands."""
    from skelfuse.sim.body import Extra

    m = tasks.walk_motion(
        "w", [(-1.0, 1.75), (1.0, 1.75)], [1.0, 1.0], np.random.default_rng(0), 1.0
    )
    body = m.body
    ahead_l = body[:, Extra.LEFT_ANKLE, 0] - body[:, Joint.LEFT_HIP, 0]  # walking along +x
    ahead_r = body[:, Extra.RIGHT_ANKLE, 0] - body[:, Joint.RIGHT_HIP, 0]
    moving = np.abs(np.gradient(body[:, Joint.PELVIS, 0])) * tasks.RATE_HZ > 0.9
    assert moving.sum() > 30
    assert 0.25 < np.abs(ahead_l[moving]).max() <= tasks.FOOT_SWING_M
    np.testing.assert_allclose(
        ahead_l[moving], -ahead_r[moving], atol=1e-9
    )  # left ahead, right behind
    sideways = body[:, Extra.LEFT_ANKLE, 1] - body[:, Joint.LEFT_HIP, 1]
    assert np.abs(sideways).max() < 1e-9  # along the way walked only
    assert abs(ahead_l[0]) < 1e-9  # standing at the start: below the hip

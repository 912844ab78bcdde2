"""The safety chain under change, time and hostile input, in-process with injected clocks:
memory through reloads and zone-set switches, frames from the future, values out of
bounds, internal errors, a wall-clock step, the serial thread's own UNKNOWN on a stall."""

from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from skelfuse.config import parse_config
from skelfuse.errors import ConfigError
from skelfuse.observation import Observation
from skelfuse.outputs.serial_link import SerialLink
from skelfuse.outputs.telegram import Telegram, TelegramChecker
from skelfuse.safety.chain import SafetyChain
from skelfuse.safety.separation import protective_distance
from skelfuse.safety.states import SafetyState, StatusBit
from skelfuse.safety.zones import Box, capsules_to_zone
from skelfuse.service import SteadyWall
from skelfuse.sim.body import PersonShape, pose
from skelfuse.skeleton import N_JOINTS, Joint

S = SafetyState
EYE = np.eye(4).tolist()


def _zone(name: str, zset: str, x: float, latch: bool = True) -> dict[str, Any]:
    return {
        "name": name,
        "set": zset,
        "level": "protective",
        "shape": "box",
        "min": [x - 0.5, -0.5, 0.0],
        "max": [x + 0.5, 0.5, 2.0],
        "restart_interlock": latch,
    }


def _cfg(zones: list[dict[str, Any]], **extra: Any):
    return parse_config(
        {
            "cameras": [{"name": "a", "to_world": EYE}, {"name": "b", "to_world": EYE}],
            "zones": zones,
            "safety": {"hold_ms": 300, "zone_set_switch": "unsigned"},
            **extra,
        },
        "test",
    )


class Person:
    """A still person standing at ``x``, seen by both cameras (camera frame = world)."""

    def __init__(self) -> None:
        self.base = pose(PersonShape(), np.zeros(2), 0.0, 0.0)[:N_JOINTS]
        self.rng = np.random.default_rng(1)

    def at(self, x: float) -> np.ndarray:
        j = self.base.copy()
        j[:, 0] += x
        return j + self.rng.normal(0.0, 0.0005, j.shape)  # never frozen bit for bit


def _feed(
    chain: SafetyChain, person: Person, x: float | None, t0: float, t1: float, seen: bool = True
) -> Any:
    """Frames of both cameras at 30 Hz from t0 to t1, a verdict after each."""
    verdict = None
    for t in np.arange(t0, t1, 1 / 30):
        for cam in ("a", "b"):
            joints = person.at(x if x is not None else 0.0)
            if not seen:
                joints = np.full_like(joints, np.nan)
            chain.observe(Observation(float(t), cam, joints), float(t))
            verdict = chain.verdict(float(t), float(t))
    return verdict


def _placed(chain: SafetyChain, person: Person, x: float, t: float = 0.0) -> float:
    """Fuse until the person is placed and every zone released; returns the time."""
    while t < 30.0:
        v = _feed(chain, person, x, t, t + 0.5)
        t += 0.5
        if v.report.state is not S.UNKNOWN:
            return t
    raise AssertionError("the person was never placed")


def test_a_reload_keeps_the_latch_and_refuses_to_drop_it():
    cfg = _cfg([_zone("table", "run", 0.0), _zone("far", "run", 5.0)])
    chain, person = SafetyChain(cfg), Person()
    t = _placed(chain, person, 0.0)
    assert chain.verdict(t, t).report.latched == ("table",)
    # a reload that changes the hold and the far zone: the latch stays
    changed = _cfg([_zone("table", "run", 0.0), _zone("far", "run", 6.0)])
    assert chain.reconfigure(changed, restart_fusion=False) is None
    # stepped out (3 m at once: placed there once the root's jump gate lets go and a
    # second frame confirms it): still latched
    v = _feed(chain, person, 3.0, t, t + 2.5)
    assert v.report.state is S.STOP
    assert v.report.latched == ("table",)
    # a reload that drops (or renames) the latched zone: refused, nothing changed
    renamed = _cfg([_zone("bench", "run", 0.0)])
    why = chain.reconfigure(renamed, restart_fusion=True)
    assert (why or "").startswith("latched:")
    assert "table" in (why or "")
    assert chain.cfg is changed
    # a reload that restarts fusion (new cameras or fusion keys) keeps the latch too
    assert chain.reconfigure(changed, restart_fusion=True) is None
    v = _feed(chain, person, 3.0, t + 2.5, t + 3.5)
    assert v.report.latched == ("table",)
    assert v.report.state is not S.CLEAR


def test_a_person_lost_near_a_zone_the_reload_drops_leaves_every_zone_unknown():
    cfg = _cfg([_zone("table", "run", 0.0, latch=False), _zone("far", "run", 5.0, False)])
    chain, person = SafetyChain(cfg), Person()
    t = _placed(chain, person, 0.0)
    v = _feed(chain, person, None, t, t + 2.0, seen=False)  # hidden while inside
    assert v.report.state is S.UNKNOWN
    assert "lost from view in or near table" in v.report.reason
    assert chain.reconfigure(_cfg([_zone("far", "run", 5.0, False)]), False) is None
    t += 1.5
    v = _feed(chain, person, None, t + 0.5, t + 2.0, seen=False)
    assert v.report.state is S.UNKNOWN
    assert v.report.zones[0][1] is S.UNKNOWN  # the zone that was far away too
    assert "reload removed" in v.report.reason
    v = _feed(chain, person, 2.5, t + 2.0, t + 4.0)  # seen again, far from every zone
    assert v.report.state is S.CLEAR


def test_switches_are_refused_while_latched_or_lost_and_a_set_switched_in_starts_held():
    zones = [
        _zone("table", "run", 0.0, latch=True),
        _zone("other", "idle", 5.0, False),
        _zone("plain", "setup", 0.0, latch=False),
    ]
    chain, person = SafetyChain(_cfg(zones)), Person()
    t = _placed(chain, person, 0.0)
    out = chain.zone_set_message(b"idle")
    assert out.reason == "latched"
    assert out.detail.startswith("latched:")
    assert chain.verdict(t, t).report.zone_set_index == 0
    assert chain.refused[("zone set", "refused")] == 1
    # a set without latches: a person lost from view in it refuses the switch
    chain, person = (
        SafetyChain(
            _cfg(zones, safety={"hold_ms": 300, "zone_set": "setup", "zone_set_switch": "unsigned"})
        ),
        Person(),
    )
    t = _placed(chain, person, 0.0)
    _feed(chain, person, None, t, t + 2.0, seen=False)
    out = chain.zone_set_message("idle")
    assert out.reason == "lost-person"
    assert "plain" in out.detail
    # seen again outside: the switch is taken and the new set starts held
    _feed(chain, person, 2.5, t + 2.0, t + 3.0)
    out = chain.zone_set_message("idle")
    assert (out.name, out.accepted, out.reason) == ("idle", True, "ok")
    v = chain.verdict(t + 3.0, t + 3.0)
    assert v.report.zone_set == "idle"
    assert v.report.zone_set_index == 1
    assert v.report.state is S.UNKNOWN  # held, though the person is far from it
    v = _feed(chain, person, 2.5, t + 3.0, t + 3.25)
    assert v.report.state is S.UNKNOWN
    v = _feed(chain, person, 2.5, t + 3.25, t + 3.5)
    assert v.report.state is S.CLEAR  # its own evidence clear for 300 ms


def test_a_frame_from_the_future_is_refused_and_never_stalls_the_other_camera():
    chain, person = SafetyChain(_cfg([_zone("far", "run", 5.0, False)])), Person()
    t = _placed(chain, person, 0.0)
    assert chain.observe(Observation(t + 86_400.0, "a", person.at(0.0)), t) is None
    assert chain.refused[("camera a", "future")] == 1
    assert "ahead of the fusion clock" in chain.last_refusal
    # camera a goes on (its clock is fine again), b too: the person stays placed
    v = _feed(chain, person, 0.0, t, t + 1.0)
    assert v.report.state is S.CLEAR
    assert v.assessment.cameras_ok == 2
    # a camera that only sends future frames goes stale; the other still places the person
    for k in range(30):
        now = t + 1.0 + k / 30
        chain.observe(Observation(now + 3600.0, "a", person.at(0.0)), now)
        chain.observe(Observation(now, "b", person.at(0.0)), now)
    v = chain.verdict(now, now)
    assert v.assessment.stale == ("a",)
    assert v.report.state is S.CLEAR  # b alone places the still person outside
    # within the allowed offset plus a tick: taken
    assert chain.observe(Observation(now + 0.005, "b", person.at(0.0)), now) is not None


def test_values_out_of_bounds_are_refused_and_counted():
    chain, person = SafetyChain(_cfg([_zone("far", "run", 5.0, False)])), Person()
    wild = person.at(0.0)
    wild[Joint.LEFT_WRIST] = [20_000.0, 0.0, 1.0]
    assert chain.observe(Observation(1.0, "a", wild), 1.0) is None
    assert chain.refused[("camera a", "out-of-bounds")] == 1
    assert "joints.left_wrist" in chain.last_refusal
    robot = '{"t": 1.0, "points": [[0, 0, 0], [0, 0, 50]], "radii": [0.1]}'
    assert "points[1]" in (chain.robot_message(robot, 1.0) or "")
    fast = '{"t": 1.0, "points": [[0, 0, 0], [0, 0, 1]], "radii": [0.1], "speed": 11}'
    assert "field 'speed'" in (chain.robot_message(fast, 1.0) or "")
    assert chain.refused[("robot state", "out-of-bounds")] == 2
    assert chain.robot is None


def test_a_zone_check_costs_the_same_for_absurd_coordinates_and_stays_conservative():
    box = Box((-0.5, -0.5, 0.0), (0.5, 0.5, 2.0))
    a = np.array([[-30_000.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    b = np.array([[30_000.0, 0.0, 1.0], [0.0, 0.0, 1.2]])
    r = np.array([0.05, 0.05])
    t0 = time.perf_counter()
    d = capsules_to_zone(a, b, r, box)
    assert time.perf_counter() - t0 < 0.05  # not seconds, not gigabytes
    assert d <= 0.0  # the long capsule passes through the box
    far_a, far_b = np.array([[-9.0, 3.0, 1.0]]), np.array([[9.0, 3.0, 1.0]])
    d = capsules_to_zone(far_a, far_b, np.array([0.05]), box)
    assert d <= 3.0 - 0.5 - 0.05  # never reported further than it is
    assert capsules_to_zone(np.array([[math.nan, 0, 0]]), far_b, np.array([0.05]), box) < 0


def test_an_internal_error_is_unknown_until_the_hold_after_the_last_one():
    chain, person = SafetyChain(_cfg([_zone("far", "run", 5.0, False)])), Person()
    t = _placed(chain, person, 0.0)
    chain.failed("control robot", t, RuntimeError("boom"))
    v = chain.verdict(t + 0.1, t + 0.1)
    assert v.report.state is S.UNKNOWN
    assert v.report.reason == "internal error: control robot"
    chain.failed("control robot", t + 0.2, RuntimeError("boom"))
    assert chain.verdict(t + 0.45, t + 0.45).report.state is S.UNKNOWN  # 0.25 s after last
    v = _feed(chain, person, 0.0, t + 0.5, t + 1.2)
    assert v.report.state is S.CLEAR
    assert chain.errors["control robot"] == 2


def test_a_wall_clock_step_moves_neither_local_frames_nor_holds():
    wall, mono = [1_800_000_000.0], [100.0]
    steady = SteadyWall(lambda: wall[0], lambda: mono[0])
    mono[0] += 1.0
    wall[0] -= 3600.0  # stepped back an hour
    assert steady() == pytest.approx(1_800_000_001.0)
    wall[0] += 7200.0
    mono[0] += 0.5
    assert steady() == pytest.approx(1_800_000_001.5)


def test_the_serial_thread_sends_unknown_itself_when_the_loop_stalls():
    link = SerialLink("pty", stall_s=0.3, stall_period_s=0.05)
    assert link.reader_path is not None
    fd = os.open(link.reader_path, os.O_RDONLY | os.O_NONBLOCK)
    checker = TelegramChecker(connection_id=1, max_data_age_ms=70_000)
    got: list[Telegram] = []
    try:
        link.start()
        clear = Telegram(1, 0, 0, 20, S.CLEAR, StatusBit.CALIBRATED, 0xFFFC)
        for _ in range(5):
            link.offer(clear)
            time.sleep(0.05)
        deadline = time.monotonic() + 1.5  # the loop "stalls": nothing offered
        while time.monotonic() < deadline:
            try:
                got += checker.feed(os.read(fd, 4096), time.monotonic())
            except BlockingIOError:
                time.sleep(0.01)
    finally:
        link.stop()
        os.close(fd)
    assert got[0].state is S.CLEAR
    unknown = [t for t in got if t.state is S.UNKNOWN]
    assert len(unknown) >= 10  # about every 50 ms from 0.3 s on
    assert all(t.zone_states == 0xFFFF and StatusBit.FAIL_SAFE in t.status for t in unknown)
    assert all(t.data_age_ms == 0xFFFF for t in unknown)
    assert not checker.faults  # the one sequence counter, no gap
    assert link.stall_telegrams >= len(unknown)
    assert replace(unknown[0], sequence=0).connection_id == 1


def test_signed_robot_states_unsigned_replayed_and_future_ones_are_refused(tmp_path):
    import json as _json

    from skelfuse.errors import FatalError
    from skelfuse.safety.robot import robot_mac

    secret = tmp_path / "robot.key"
    secret.write_text("fedcba9876543210fedcba9876543210\n")
    os.chmod(secret, 0o600)
    cfg = _cfg(
        [_zone("far", "run", 5.0, False)], robot={"source": "zenoh", "secret_file": str(secret)}
    )
    chain = SafetyChain(cfg)
    key = b"fedcba9876543210fedcba9876543210"

    def state(t: float, sign: bool = True, key: bytes = key) -> str:
        body: dict[str, Any] = {
            "t": t,
            "points": [[5.0, 5.0, 0.0], [5.0, 5.0, 1.0]],
            "radii": [0.1],
        }
        if sign:
            body["mac"] = robot_mac(key, "cell", body)
        return _json.dumps(body)

    assert chain.robot_message(state(10.0), 10.0) is None
    assert chain.robot is not None
    assert chain.robot.t == 10.0
    assert "got none" in (chain.robot_message(state(10.1, sign=False), 10.1) or "")
    assert "wrong mac" in (chain.robot_message(state(10.2, key=b"x" * 32), 10.2) or "")
    assert "not after" in (chain.robot_message(state(10.0), 10.3) or "")  # a replay
    assert "ahead of the fusion clock" in (chain.robot_message(state(99.0), 10.4) or "")
    assert chain.robot.t == 10.0  # none of them refreshed the state: it goes stale
    refused = chain.refused_by_source()["robot state"]
    assert refused == {"unsigned": 1, "wrong-mac": 1, "replay": 1, "future": 1}
    os.chmod(secret, 0o644)
    with pytest.raises(FatalError, match="readable by others"):
        SafetyChain(cfg)


def test_the_calibrated_bit_follows_the_recorded_residuals():
    """A camera calibrated within the limit (or with no record: the integrator's) is
    calibrated; one over the limit makes every zone UNKNOWN with that reason."""
    zones = [_zone("z", "default", 5.0, latch=False)]

    def chain_with(residual_b: float | None) -> SafetyChain:
        cams = [
            {"name": "a", "to_world": EYE},
            {"name": "b", "to_world": EYE}
            | ({} if residual_b is None else {"calibration_residual_m": residual_b}),
        ]
        return SafetyChain(
            parse_config({"cameras": cams, "zones": zones, "safety": {"hold_ms": 300}}, "test")
        )

    person = Person()
    for residual in (None, 0.012):
        chain = chain_with(residual)
        t = _placed(chain, person, 0.0)
        v = _feed(chain, person, 0.0, t, t + 0.2)
        assert v.report.state is S.CLEAR
        assert StatusBit.CALIBRATED in v.assessment.status
    chain = chain_with(0.08)
    v = _feed(chain, person, 0.0, 0.0, 3.0)
    assert v.report.state is S.UNKNOWN
    assert StatusBit.CALIBRATED not in v.assessment.status
    assert v.report.reason == "camera b: calibration residual 0.080 m over 0.050 m"
    with pytest.raises(ConfigError, match="calibration_residual_m"):
        chain_with(-1.0)


def test_a_single_form_person_not_fused_is_judged_by_the_joints_the_views_are_sure_of():
    """Seen only as a shoulder for longer than the fusion may extrapolate, the single
    form's person is no longer fused; the views still place them (a large adult's body
    round the shoulder): clear far from the zones, STOP the moment that body reaches one,
    UNKNOWN when the cameras are sure of no joint (the depth may be an occluder's)."""
    chain = SafetyChain(_cfg([_zone("table", "run", 0.0), _zone("far", "run", 5.0)]))
    person = Person()

    def feed(t0: float, x: float, confidence: float, only: Joint | None = None) -> Any:
        for t in np.arange(t0, t0 + 1.0, 1 / 30):
            for cam in ("a", "b"):
                joints = person.at(x)
                if only is not None:
                    joints[np.arange(N_JOINTS) != only] = np.nan
                conf = np.full(N_JOINTS, confidence)
                frame = chain.observe(Observation(float(t), cam, joints, None, conf), float(t))
            verdict = chain.verdict(float(t), float(t))
        return frame, verdict.report

    _, r = feed(0.0, 2.5, 0.9)
    assert r.state is S.CLEAR
    frame, r = feed(1.0, 2.5, 0.9, Joint.RIGHT_SHOULDER)
    assert not frame.valid  # nothing fused to vouch for any more
    assert r.state is S.CLEAR, r.reason  # the body round the shoulder reaches no zone
    frame, r = feed(2.0, 1.2, 0.9, Joint.RIGHT_SHOULDER)
    assert not frame.valid
    assert dict((n, s) for n, s, _ in r.zones) == {"table": S.STOP, "far": S.CLEAR}
    _, r = feed(3.0, 2.5, 0.1, Joint.RIGHT_SHOULDER)
    assert r.state is S.UNKNOWN
    assert "cannot place" in r.reason


def test_s_p_takes_a_runners_measured_speed_and_not_a_still_persons_jitter():
    """Through the whole chain: a person standing still 3 m from a static arm is judged
    with ISO 13855's 1.6 m/s in S_p (their fused joints' jitter is no speed), one running
    past at 2.5 m/s with about that speed (S_p wider by about 0.9 m/s x (T_r + T_s))."""
    robot = {
        "source": "static",
        "points": [[0.0, 3.0, 0.8], [0.0, 3.0, 1.4]],
        "radii": [0.1],
        "reaction_time_s": 0.2,
        "stopping_time_s": 0.3,
    }
    required = {}
    for name, speed in (("still", 0.0), ("running", 2.5)):
        chain = SafetyChain(_cfg([_zone("far", "run", 8.0)], robot=robot))
        person = Person()
        person.rng = np.random.default_rng(2)
        person.base = person.base + person.rng.normal(0.0, 0.01, person.base.shape)
        out = []
        for t in np.arange(0.0, 3.0, 1 / 30):
            for cam in ("a", "b"):
                joints = person.at(-2.0 + speed * t)
                joints += person.rng.normal(0.0, 0.01, joints.shape)  # 1 cm per camera
                chain.observe(Observation(float(t), cam, joints), float(t))
            r = chain.verdict(float(t), float(t)).report
            if t > 2.0 and r.required_m is not None:
                out.append(r.required_m)
        assert out
        required[name] = float(np.median(out))
    cfg = _cfg([_zone("far", "run", 8.0)], robot=robot).safety.robot
    still_s_p, _ = protective_distance(cfg, cfg.speed_m_s, 0.0)
    assert 0.05 < required["still"] - still_s_p < 0.6  # ISO's 1.6 m/s; Z_d its margins
    # 0.9 m/s more for T_r + T_s = 0.5 s, and the wider radii of a body in motion
    assert 0.45 < required["running"] - required["still"] < 0.45 + 0.4

"""The safety core: zone geometry, body capsules, the flag state machine (every transition,
injected clock), separation distance, the judge's doubt rules, resets, bad zone configs."""

from __future__ import annotations

import hashlib
import hmac
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from skelfuse.config import parse_config
from skelfuse.errors import ConfigError
from skelfuse.fusion import kinematics
from skelfuse.fusion.fuser import EXTRAPOLATED, CameraModel, Fuser
from skelfuse.fusion.params import IMPROVED
from skelfuse.observation import FusedFrame
from skelfuse.safety.assessment import Assessment
from skelfuse.safety.body import BodyModel, person_capsules, uncertainty_margin
from skelfuse.safety.commands import NAME_FIELD, CommandVerifier, command_mac
from skelfuse.safety.flags import SOMEONE, STRAY, Evidence, ZoneFlags
from skelfuse.safety.judge import (
    FrameFacts,
    PersonFacts,
    SafetyJudge,
    gather_facts,
    view_placement,
)
from skelfuse.safety.robot import RobotState, parse_robot_state
from skelfuse.safety.separation import protective_distance, segment_distances
from skelfuse.safety.settings import RobotConfig
from skelfuse.safety.states import NO_VALUE_U16, SafetyState, StatusBit
from skelfuse.safety.zones import SEGMENT_STEP_M, Box, Cylinder, Prism, capsules_to_zone
from skelfuse.skeleton import N_JOINTS, Joint, Link

S = SafetyState
EYE = np.eye(4).tolist()


# --- zones -----------------------------------------------------------------------------
def test_point_distances_to_each_shape():
    p = np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [2.0, 3.0, 0.5], [0.5, 0.5, 3.0]])
    box = Box((0, 0, 0), (1, 1, 1))
    np.testing.assert_allclose(box.distance(p), [0, 1.0, math.hypot(1, 2), 2.0])
    # a 2 x 1 box turned 90 degrees about its centre (1, 0.5) becomes 1 wide, 2 deep
    turned = Box((0, 0, 0), (2, 1, 1), yaw_deg=90)
    q = np.array([[1.0, 1.4, 0.5], [1.0, 1.6, 0.5], [1.6, 0.5, 0.5]])
    np.testing.assert_allclose(turned.distance(q), [0.0, 0.1, 0.1], atol=1e-9)
    cyl = Cylinder((0, 0), 1.0, 0.0, 2.0)
    q = np.array([[0.5, 0, 1], [3, 0, 1], [0, 0, 3], [2, 0, 3]])
    np.testing.assert_allclose(cyl.distance(q), [0, 2, 1, math.sqrt(2)])
    # an L-shaped (concave) floor polygon: the notch is outside
    ell = Prism(((0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)), 0.0, 2.0)
    q = np.array([[0.5, 1.5, 1], [1.5, 1.5, 1], [1.5, 0.5, 1], [3, 0.5, 1]])
    np.testing.assert_allclose(ell.distance(q), [0, 0.5, 0, 1.0])


def test_a_capsule_enters_a_zone_even_when_no_joint_does():
    box = Box((0.0, 0.0, 0.0), (1.0, 1.0, 2.0))
    # a forearm passing a corner: both ends outside, its middle 4 cm inside
    a, b = np.array([[-0.3, 0.5, 1.0]]), np.array([[0.5, 1.3, 1.0]])
    assert box.distance(np.vstack([a, b])).min() > 0.2
    assert capsules_to_zone(a, b, np.array([0.05]), box) <= 0.0
    # conservative: never further than it is, and off by at most half a sampling step
    far_a, far_b = np.array([[1.3, 0.0, 1.0]]), np.array([[1.3, 1.0, 1.0]])
    d = capsules_to_zone(far_a, far_b, np.array([0.05]), box)
    assert 0.25 - SEGMENT_STEP_M / 2 - 1e-9 <= d <= 0.25


def _joints(at=(0.0, 0.0)) -> np.ndarray:
    j = np.full((N_JOINTS, 3), np.nan)
    x, y = at
    j[Joint.PELVIS] = (x, y, 1.0)
    j[Joint.SPINE] = (x, y, 1.4)
    j[Joint.SHOULDER_MID] = (x, y, 1.5)
    j[Joint.LEFT_HIP], j[Joint.RIGHT_HIP] = (x - 0.1, y, 1.0), (x + 0.1, y, 1.0)
    j[Joint.LEFT_SHOULDER], j[Joint.RIGHT_SHOULDER] = (x - 0.2, y, 1.5), (x + 0.2, y, 1.5)
    j[Joint.LEFT_ELBOW], j[Joint.RIGHT_ELBOW] = (x - 0.2, y, 1.2), (x + 0.2, y + 0.3, 1.5)
    j[Joint.LEFT_WRIST], j[Joint.RIGHT_WRIST] = (x - 0.2, y, 0.95), (x + 0.2, y + 0.55, 1.5)
    return j


def test_body_capsules_reach_beyond_the_joints():
    body = BodyModel()
    a, b, r = person_capsules(_joints(), body, margin_m=0.0)
    ends = np.vstack([a, b])
    assert ends[:, 2].min() == pytest.approx(0.0)  # legs to the floor
    assert ends[:, 2].max() == pytest.approx(1.5 + body.head_height_m)  # the head
    # the fingertips (the hand capsule's far surface) at the hand's length past the wrist
    assert (b[:, 1] + r).max() == pytest.approx(0.55 + body.hand_length_m)
    assert uncertainty_margin(body, 0.1, 2, True) == pytest.approx(
        body.base_margin_m
        + 2.0 * 0.1
        + 2 * body.extrapolated_link_margin_m
        + body.degraded_margin_m
    )
    legs = np.isclose(r, body.leg_radius_m + body.stride_margin_m)
    assert legs.sum() == 2  # the legs carry a stride's reach even at margin 0
    for margin in (0.2, 0.5):
        _, _, r2 = person_capsules(_joints(), body, margin_m=margin)
        np.testing.assert_allclose((r2 - r)[~legs], margin)
        np.testing.assert_allclose(r2[legs], body.leg_radius_m + max(margin, body.stride_margin_m))


def test_an_arm_beyond_a_stale_link_is_a_ball_as_long_as_the_arm():
    """The left upper arm extrapolated too long: its elbow, wrist and hand become one ball
    round the left shoulder (the arm's length plus the hand), whatever the extrapolation
    says; every other capsule stays as it was."""
    body = BodyModel()
    j = _joints()
    lengths = np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25])
    stale = np.zeros(8, dtype=bool)
    stale[Link.LEFT_UPPER_ARM] = True
    reach = kinematics.reach_bounds(stale, lengths)
    a0, b0, _ = person_capsules(j, body, 0.05)
    a, b, r = person_capsules(j, body, 0.05, reach)
    assert a.shape == a0.shape
    moved = ~(np.isclose(a, a0).all(axis=1) & np.isclose(b, b0).all(axis=1))
    assert moved.sum() == 3  # upper arm, forearm, hand
    np.testing.assert_allclose(a[moved], np.tile(j[Joint.LEFT_SHOULDER], (3, 1)))
    np.testing.assert_allclose(b[moved], a[moved])  # balls
    arm = 0.3 + 0.25
    np.testing.assert_allclose(
        np.sort(r[moved]),
        np.sort(
            [
                body.upper_arm_radius_m + 0.05 + 0.3,
                body.forearm_radius_m + 0.05 + arm,
                0.05 + arm + body.hand_length_m,  # the fingertips at the hand's length
            ]
        ),
    )
    # a wrist the extrapolation put far away still lies inside the ball it is bounded by
    j_far = j.copy()
    j_far[Joint.LEFT_ELBOW] = (5.0, 5.0, 5.0)
    j_far[Joint.LEFT_WRIST] = (6.0, 5.0, 5.0)
    a2, _, _ = person_capsules(j_far, body, 0.0, reach)
    assert np.linalg.norm(a2 - j[Joint.LEFT_SHOULDER], axis=1).min() == 0.0
    assert np.isclose(a2, 5.0).sum() == 0  # nothing placed where the extrapolation said


def test_the_judge_stops_for_an_arm_that_may_reach_into_a_zone():
    """A person 0.45 m from the protective box, the near arm extrapolated pointing away:
    CLEAR while the arm is measured, STOP once the frame only bounds it by its length."""
    judge = SafetyJudge(_cfg())
    j = _joints(at=(0.35, -0.5))  # right shoulder at x = 0.55, the box from x = 1.0
    j[Joint.RIGHT_ELBOW] = (0.55, -0.5, 1.2)
    j[Joint.RIGHT_WRIST] = (0.55, -0.5, 0.95)
    lengths = np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25])
    stale = np.zeros(8, dtype=bool)
    judge.judge(FrameFacts(-1.0, _ok(), j, views={"a": j}))
    r = judge.judge(FrameFacts(0.0, _ok(), j, kinematics.reach_bounds(stale, lengths)))
    assert r.zones[0][1] is S.CLEAR
    stale[Link.RIGHT_UPPER_ARM] = True
    r = judge.judge(FrameFacts(0.1, _ok(), j, kinematics.reach_bounds(stale, lengths)))
    assert r.zones[0][1] is S.STOP


def _clavicle_stale():
    """A person 0.55 m from the protective box's face (x = 1.0), the right arm hanging at
    x = 0.45; the right clavicle unmeasured too long, so the fused skeleton only bounds
    the arm (a ball round the shoulder midpoint, 0.75 m of arm), and its extrapolation put
    the arm inside the box."""
    j = _joints(at=(0.25, -0.5))
    j[Joint.RIGHT_ELBOW] = (0.45, -0.5, 1.2)
    j[Joint.RIGHT_WRIST] = (0.45, -0.5, 0.95)
    stale = np.zeros(8, dtype=bool)
    stale[Link.RIGHT_CLAVICLE] = True
    reach = kinematics.reach_bounds(stale, np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25]))
    fused = j.copy()
    fused[[Joint.RIGHT_SHOULDER, Joint.RIGHT_ELBOW, Joint.RIGHT_WRIST]] = (1.5, -0.5, 1.5)
    return j, fused, reach


def _box_state(fused, reach, sure_views, people=False, sources=None):
    judge = SafetyJudge(_cfg())
    clear = _joints(at=(-3.0, -0.5))
    judge.judge(FrameFacts(-1.0, _ok(), clear, views={"a": clear}))
    if sources is None:  # the fusion took camera a's arm links, the clavicle from nobody
        sources = tuple(EXTRAPOLATED if k == Link.RIGHT_CLAVICLE else "a" for k in Link)
    if people:
        person = PersonFacts(
            1, fused, reach, views=sure_views, confirmed=True, link_sources=sources
        )
        facts = FrameFacts(0.0, _ok(), None, people=[person])
    else:
        facts = FrameFacts(0.0, _ok(), fused, reach, sure_views=sure_views, link_sources=sources)
    return dict((n, st) for n, st, _ in judge.judge(facts).zones)["cell"]


def test_an_arm_beyond_a_stale_link_is_judged_where_a_camera_sees_it():
    """The arm's ball reaches into the box (STOP); the camera whose forearm the fusion
    took, sure of the hanging arm and of the torso where the person is placed, places it
    where it hangs (CLEAR), and its forearm pointing into the box, STOP. A view whose
    torso lies 1 m off (an occluder's depth), whose wrist lies outside the ball, whose
    forearm is not the fused length, or whose forearm the fusion did not take (another
    camera's, or none) leaves the ball as it was. Both forms, the single one and a
    confirmed person."""
    j, fused, reach = _clavicle_stale()
    hanging = np.full((N_JOINTS, 3), np.nan)
    for k in (Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.RIGHT_ELBOW, Joint.RIGHT_WRIST):
        hanging[k] = j[k]
    reaching = hanging.copy()
    reaching[Joint.RIGHT_WRIST] = (0.7, -0.5, 1.2)  # the forearm level, into the box
    elsewhere = hanging + np.array([0.0, 1.0, 0.0])
    wild = hanging.copy()
    wild[Joint.RIGHT_WRIST] = (0.45, 1.5, 0.95)  # 2 m from the elbow
    stretched = hanging.copy()
    stretched[Joint.RIGHT_WRIST] = (0.45, -0.5, 0.75)  # a 0.45 m forearm: another depth
    not_taken = tuple(
        EXTRAPOLATED if k in (Link.RIGHT_CLAVICLE, Link.RIGHT_FOREARM) else "a" for k in Link
    )
    other = tuple("b" if k == Link.RIGHT_FOREARM else s for k, s in enumerate(not_taken))
    for people in (False, True):
        assert _box_state(fused, reach, {}, people) is S.STOP
        assert _box_state(fused, reach, {"a": hanging}, people) is S.CLEAR
        assert _box_state(fused, reach, {"a": reaching}, people) is S.STOP
        assert _box_state(fused, reach, {"a": elsewhere}, people) is S.STOP
        assert _box_state(fused, reach, {"a": wild}, people) is S.STOP
        assert _box_state(fused, reach, {"a": stretched}, people) is S.STOP
        assert _box_state(fused, reach, {"a": hanging}, people, not_taken) is S.STOP
        assert _box_state(fused, reach, {"a": hanging}, people, other) is S.STOP


def test_a_capsule_between_two_balls_holds_every_segment_from_one_to_the_other():
    """The right shoulder bounded by a ball round the seen elbow (the upper arm's length),
    the shoulder midpoint placed: the clavicle's capsule runs between the two, as thick as
    the larger bound, so wherever the shoulder lies in its ball the clavicle is inside
    (a thin trunk and head, so that no other capsule holds it)."""
    body = BodyModel(stride_margin_m=0.0, torso_radius_m=0.01, head_radius_m=0.01)
    j = _joints()
    j[Joint.RIGHT_ELBOW], j[Joint.RIGHT_WRIST] = (0.6, 0.0, 1.5), (0.6, 0.0, 1.25)
    anchor, radius = np.arange(N_JOINTS), np.zeros(N_JOINTS)
    anchor[Joint.RIGHT_SHOULDER], radius[Joint.RIGHT_SHOULDER] = int(Joint.RIGHT_ELBOW), 0.3
    j[Joint.RIGHT_SHOULDER] = np.nan
    margins = np.full(N_JOINTS, 0.05)
    a, b, r = person_capsules(j, body, margins, (anchor, radius))
    rng = np.random.default_rng(3)
    for _ in range(200):
        u = rng.normal(size=3)
        shoulder = j[Joint.RIGHT_ELBOW] + u / np.linalg.norm(u) * 0.3 * rng.uniform() ** (1 / 3)
        for t in np.linspace(0.0, 1.0, 11):  # along the clavicle
            x = (1 - t) * j[Joint.SHOULDER_MID] + t * shoulder
            seg = segment_distances(x[None], x[None], a, b)[0] - r
            assert seg.min() <= 1e-9


# --- the flag state machine ------------------------------------------------------------
def _flags(latching: frozenset[str] = frozenset()) -> ZoneFlags:
    f = ZoneFlags(["z"], hold_s=0.5, latching=latching)
    assert f.update(-1.0, {"z": Evidence(S.CLEAR)}, True) == {"z": S.UNKNOWN}  # starts held
    assert f.update(-0.5, {"z": Evidence(S.CLEAR)}, True) == {"z": S.CLEAR}  # after the hold
    return f


def test_assert_at_once_and_release_only_after_the_hold():
    f = _flags()
    assert f.update(1.0, {"z": Evidence(S.STOP, near=True)}, True)["z"] is S.STOP
    assert f.update(1.1, {"z": Evidence(S.CLEAR)}, True)["z"] is S.STOP  # hold starts
    assert f.update(1.3, {"z": Evidence(S.WARN, near=True)}, True)["z"] is S.STOP
    assert f.update(1.59, {"z": Evidence(S.CLEAR)}, True)["z"] is S.STOP
    # 0.51 s at WARN or better, but not at CLEAR (the WARN at 1.3): WARN, not CLEAR
    assert f.update(1.61, {"z": Evidence(S.CLEAR)}, True)["z"] is S.WARN
    assert f.update(2.08, {"z": Evidence(S.CLEAR)}, True)["z"] is S.WARN
    assert f.update(2.1, {"z": Evidence(S.CLEAR)}, True)["z"] is S.CLEAR  # 0.51 s since 1.59
    assert f.update(2.11, {"z": Evidence(S.WARN)}, True)["z"] is S.WARN  # assert at once


def test_a_flicker_during_the_hold_restarts_it():
    f = _flags()
    f.update(0.1, {"z": Evidence(S.STOP)}, True)
    f.update(0.2, {"z": Evidence(S.CLEAR)}, True)
    f.update(0.6, {"z": Evidence(S.STOP)}, True)  # back in: re-asserted, hold reset
    assert f.update(0.9, {"z": Evidence(S.CLEAR)}, True)["z"] is S.STOP
    assert f.update(1.41, {"z": Evidence(S.CLEAR)}, True)["z"] is S.CLEAR


def test_latch_holds_stop_until_a_reset_of_a_clear_zone():
    f = _flags(frozenset({"z"}))
    f.update(1.0, {"z": Evidence(S.STOP)}, True)
    assert f.update(5.0, {"z": Evidence(S.CLEAR)}, True)["z"] is S.STOP  # latched
    assert f.latched() == ["z"]
    f.update(5.1, {"z": Evidence(S.WARN)}, True)
    assert "not clear now" in (f.reset("z") or "")  # refused: not clear now
    f.update(5.2, {"z": Evidence(S.CLEAR)}, True)
    assert f.reset("z") is None
    assert f.update(5.3, {"z": Evidence(S.CLEAR)}, True)["z"] is S.CLEAR
    assert "neither latched" in (f.reset("z") or "")  # nothing to reset
    assert "no zone 'y'" in (f.reset("y") or "")


def test_a_person_lost_inside_keeps_the_zone_unknown_until_seen_again_or_reset():
    f = _flags()
    f.update(1.0, {"z": Evidence(S.STOP, near=True)}, True)
    # hidden (by the robot): the data says nothing is there, but nobody is seen either
    for t in (1.1, 2.0, 9.0):
        assert f.update(t, {"z": Evidence(S.CLEAR)}, False)["z"] is S.UNKNOWN
    assert f.lost_inside() == ["z"]
    f.update(9.1, {"z": Evidence(S.CLEAR)}, True)  # seen again, outside
    assert f.lost_inside() == []
    assert f.update(9.7, {"z": Evidence(S.CLEAR)}, True)["z"] is S.CLEAR  # after the hold
    # lost again while near, then an operator reset
    f.update(10.0, {"z": Evidence(S.CLEAR, near=True)}, True)
    assert f.update(10.1, {"z": Evidence(S.CLEAR)}, False)["z"] is S.UNKNOWN
    assert f.reset("z") is None
    assert f.update(10.2, {"z": Evidence(S.CLEAR)}, False)["z"] is S.CLEAR


def test_a_stray_neither_stands_in_for_a_lost_person_nor_is_lost_itself():
    """Person 1 near the zone is hidden while a stray (a view no track follows) is placed
    elsewhere: the zone waits for person 1 all the same; the stray itself, near the zone
    and then gone, leaves nothing behind (it is never counted), and does not count
    towards the people that must be placed again."""
    f = _flags()
    f.update(1.0, {"z": Evidence(S.CLEAR, near={1})}, {1})
    assert f.update(1.1, {"z": Evidence(S.CLEAR)}, {STRAY})["z"] is S.UNKNOWN
    assert f.lost_inside() == ["z"]
    f.update(1.2, {"z": Evidence(S.CLEAR)}, {2, STRAY})  # one placed, as before: released
    assert f.lost_inside() == []
    g = _flags()
    g.update(1.0, {"z": Evidence(S.CLEAR, near={STRAY})}, {1, STRAY})
    g.update(1.1, {"z": Evidence(S.CLEAR)}, {1})
    assert g.lost_inside() == []


def test_a_newcomer_too_far_to_be_the_lost_person_does_not_release_the_zone():
    """Person 1 is lost inside the zone while person 2 stays placed elsewhere; person 3,
    placed 0.4 s later where the judge finds the lost person cannot have walked (no lost
    person in their ``could_be``), is somebody else: counting them would release the
    zone while person 1 may still be inside, and walking up to the zone later does not
    make them person 1. Person 4, placed where person 1 could be by then, completes the
    count and the zone is released; one placed with nothing known of them could be
    anyone."""
    f = _flags()
    f.update(1.0, {"z": Evidence(S.STOP, near={1})}, {1, 2})
    assert f.update(1.1, {"z": Evidence(S.CLEAR)}, {2})["z"] is S.UNKNOWN
    nobody: frozenset[int] = frozenset()
    assert f.update(1.5, {"z": Evidence(S.CLEAR)}, {2, 3}, {3: nobody})["z"] is S.UNKNOWN
    assert f.update(4.0, {"z": Evidence(S.CLEAR, near={3})}, {2, 3})["z"] is S.UNKNOWN
    assert f.lost_inside() == ["z"]
    assert f.lost_people() == {1}
    f.update(5.0, {"z": Evidence(S.CLEAR)}, {2, 3, 4}, {4: frozenset({1})})
    assert f.lost_inside() == []
    assert f.update(5.6, {"z": Evidence(S.CLEAR)}, {2, 3, 4})["z"] is S.CLEAR
    g = _flags()
    g.update(1.0, {"z": Evidence(S.STOP, near={1})}, {1})
    g.update(1.1, {"z": Evidence(S.CLEAR)}, set())
    g.update(1.2, {"z": Evidence(S.CLEAR)}, {5})  # nothing known of them: could be 1
    assert g.lost_inside() == []


def test_a_person_hidden_while_nobody_could_be_placed_is_missed_once_people_are():
    """While someone in view cannot be placed (:data:`SOMEONE`: every zone UNKNOWN),
    person 1, who was inside the zone, is hidden; once people are placed again and 1 is
    not among them, the zone waits for them (before, the doubt's SOMEONE stood in for
    everyone who had been near, and the zone was CLEAR after its hold with person 1
    inside). Nor does an unplaced person count as one placed again: a zone waiting for
    its lost person stays waiting through a doubt."""
    f = _flags()
    f.update(1.0, {"z": Evidence(S.STOP, near={1})}, {1, 2})
    for t in (1.1, 1.4):
        assert f.update(t, {"z": Evidence(S.UNKNOWN, near={SOMEONE})}, {SOMEONE})["z"] is (
            S.UNKNOWN
        )
    for t in (1.5, 2.5):
        assert f.update(t, {"z": Evidence(S.CLEAR)}, {2})["z"] is S.UNKNOWN
    assert f.lost_inside() == ["z"]
    g = _flags()
    g.update(1.0, {"z": Evidence(S.STOP, near={1})}, {1})
    g.update(1.1, {"z": Evidence(S.CLEAR)}, set())  # lost inside
    g.update(1.2, {"z": Evidence(S.UNKNOWN, near={SOMEONE})}, {SOMEONE})
    assert g.lost_inside() == ["z"]
    for t in (1.3, 2.5):  # the unplaced one placed where person 1 cannot be: somebody else
        assert g.update(t, {"z": Evidence(S.CLEAR)}, {2}, {2: frozenset()})["z"] is S.UNKNOWN


def test_a_person_who_leaves_from_far_away_leaves_nothing_behind():
    f = _flags()
    f.update(1.0, {"z": Evidence(S.CLEAR, near=False)}, True)
    assert f.update(1.1, {"z": Evidence(S.CLEAR)}, False)["z"] is S.CLEAR


def test_camera_loss_is_unknown_and_release_needs_the_hold():
    f = _flags()
    assert f.update(1.0, {}, False)["z"] is S.UNKNOWN  # no evidence: cannot vouch
    assert f.update(1.2, {"z": Evidence(S.CLEAR)}, True)["z"] is S.UNKNOWN
    assert f.update(1.71, {"z": Evidence(S.CLEAR)}, True)["z"] is S.CLEAR


# --- separation ------------------------------------------------------------------------
def test_protective_separation_distance_follows_iso_13855_speeds():
    r = RobotConfig(
        source="static",
        reaction_time_s=0.1,
        stopping_time_s=0.1,
        stopping_distance_m=0.05,
        intrusion_m=0.0,
        robot_uncertainty_m=0.0,
    )
    s, v = protective_distance(r, v_robot=0.5, z_d=0.0)
    assert v == 2.0
    assert s == pytest.approx(2.0 * 0.2 + 0.05 + 0.05)  # 0.5 m: stays at 2.0
    slow = RobotConfig(source="static", reaction_time_s=0.3, stopping_time_s=0.4)
    s, v = protective_distance(slow, v_robot=1.0, z_d=0.05)
    rest = 1.0 * 0.3 + slow.stopping_distance_m + slow.intrusion_m + 0.05 + slow.robot_uncertainty_m
    assert v == 1.6
    assert s == pytest.approx(1.6 * 0.7 + rest)  # over 0.5 m: 1.6 m/s
    s, v = protective_distance(slow, v_robot=1.0, z_d=0.05, v_human_measured=2.5)
    assert v == 2.5
    assert s == pytest.approx(2.5 * 0.7 + rest)  # measured faster: used
    # T_r runs from the verdict: the arm's motion since its state was taken comes on top
    s, _ = protective_distance(slow, v_robot=1.0, z_d=0.05, robot_age_s=0.08)
    assert s == pytest.approx(1.6 * 0.7 + rest + 1.0 * 0.08)
    assert protective_distance(slow, 1.0, 0.05, robot_age_s=-1.0)[0] == pytest.approx(
        1.6 * 0.7 + rest
    )  # a state stamped after the verdict moves nothing back


def test_segment_distances_match_brute_force():
    rng = np.random.default_rng(3)
    a0, a1, b0, b1 = (rng.normal(size=(15, 3)) for _ in range(4))
    a1[0] = a0[0]  # a point
    b1[1] = b0[1] + 1e-14  # degenerate
    d = segment_distances(a0, a1, b0, b1)
    s = np.linspace(0, 1, 501)
    P = a0[:, None] + s[None, :, None] * (a1 - a0)[:, None]
    Q = b0[:, None] + s[None, :, None] * (b1 - b0)[:, None]
    brute = np.linalg.norm(P[:, None, :, None] - Q[None, :, None, :], axis=-1).min(axis=(2, 3))
    assert np.all(d <= brute + 1e-9)
    np.testing.assert_allclose(d, brute, atol=5e-3)


# --- the judge -------------------------------------------------------------------------
def _cfg(**extra):
    data = {
        "cameras": [{"name": "a", "to_world": EYE}, {"name": "b", "to_world": EYE}],
        "zones": [
            {
                "name": "cell",
                "set": "run",
                "level": "protective",
                "shape": "box",
                "min": [1.0, -1.0, 0.0],
                "max": [2.0, 1.0, 2.0],
                "restart_interlock": True,
            },
            {
                "name": "aisle",
                "set": "run",
                "level": "warning",
                "shape": "cylinder",
                "center": [0.0, 0.0],
                "radius": 0.5,
                "z_min": 0.0,
                "z_max": 2.0,
            },
            {
                "name": "cell",
                "set": "setup",
                "level": "protective",
                "shape": "prism",
                "polygon": [[3, 3], [4, 3], [4, 4]],
                "z_min": 0.0,
                "z_max": 2.0,
            },
        ],
        **extra,
    }
    return parse_config(data, "test").safety


NO_STRIDE = {"safety": {"body": {"stride_margin_m": 0.0}}}
"""A cell whose legs grow with the margin like every capsule (the stride's floor on the
legs' margin aside, tested on its own), for the tests of the margin's other parts."""


def _ok(cams_ok: int = 2, age_ms: int = 20) -> Assessment:
    return Assessment(S.CLEAR, StatusBit.CALIBRATED, age_ms, cams_ok, 2, (), "ok")


def test_the_judge_flags_the_zone_the_body_enters():
    judge = SafetyJudge(_cfg())
    far = _joints(at=(5.0, 5.0))
    r = judge.judge(FrameFacts(-1.0, _ok(), far, views={"a": far, "b": far}))
    assert r.state is S.UNKNOWN  # every zone starts held
    r = judge.judge(FrameFacts(0.0, _ok(), far, views={"a": far, "b": far}))
    assert r.state is S.CLEAR
    assert [s for _, s, _ in r.zones] == [S.CLEAR, S.CLEAR]
    near = _joints(at=(0.5, 2.0))  # right hand at y = 2.55..2.75: outside both
    inside = _joints(at=(0.0, 0.0))  # in the aisle cylinder
    r = judge.judge(FrameFacts(0.1, _ok(), inside, views={"a": inside}))
    assert dict((n, s) for n, s, _ in r.zones) == {"cell": S.CLEAR, "aisle": S.WARN}
    assert r.state is S.WARN
    reach = _joints(at=(0.75, 0.0))  # torso outside the box, the right arm in it
    r = judge.judge(FrameFacts(0.2, _ok(), reach, views={"a": reach}))
    assert r.zones[0][1] is S.STOP
    assert r.zones[0][2] == 0.0
    assert r.state is S.STOP
    _ = near


def test_doubt_makes_every_zone_unknown():
    judge = SafetyJudge(_cfg())
    j = _joints(at=(5.0, 5.0))
    dark = Assessment(
        S.UNKNOWN, StatusBit.FAIL_SAFE, NO_VALUE_U16, 0, 2, ("a", "b"), "no camera delivers"
    )
    r = judge.judge(FrameFacts(0.0, dark, j))
    assert r.state is S.UNKNOWN
    assert r.fail_safe
    assert r.reason == "no camera delivers"
    assert {s for _, s, _ in r.zones} == {S.UNKNOWN}
    # someone in view whom fusion cannot place
    r = judge.judge(FrameFacts(1.0, _ok(), None, views={"a": j}))
    assert r.state is S.UNKNOWN
    assert "cannot place" in r.reason
    # two cameras that disagree about where the person is: judged at both places, and
    # once that has lasted MOVED_CAMERA_S, every zone UNKNOWN (a camera moved?)
    other = _joints(at=(5.0, 6.0))
    r = judge.judge(FrameFacts(2.0, _ok(), j, views={"a": j, "b": other}))
    assert "cameras a and b disagree" not in r.reason
    r = judge.judge(FrameFacts(2.6, _ok(), j, views={"a": j, "b": other}))
    assert r.state is S.UNKNOWN
    assert "cameras a and b disagree about every person both see" in r.reason
    # the person we could not place is gone from view: they may be anywhere, so every zone
    # waits for them to be seen again
    r = judge.judge(FrameFacts(3.0, _ok(), None, views={"a": np.full((N_JOINTS, 3), np.nan)}))
    assert r.state is S.UNKNOWN
    assert "person lost from view in or near cell, aisle" in r.reason
    # seen again, placed, far from every zone: clear after the hold
    judge.judge(FrameFacts(3.1, _ok(), j, views={"a": j}))
    r = judge.judge(FrameFacts(3.7, _ok(), j, views={"a": j}))
    assert r.state is S.CLEAR


def test_robot_state_loss_is_unknown_with_separation_monitoring():
    robot = {"source": "zenoh", "reaction_time_s": 0.1, "stopping_time_s": 0.1, "staleness_ms": 100}
    judge = SafetyJudge(_cfg(robot=robot))
    j = _joints(at=(5.0, 5.0))
    arm = RobotState(1.0, np.array([[5.0, 6.0, 0.8], [5.0, 6.0, 1.4]]), np.array([0.1]), 0.5)
    earlier = RobotState(0.5, arm.points, arm.radii, 0.5)
    r = judge.judge(FrameFacts(0.5, _ok(), j, views={"a": j}, robot=earlier))
    assert r.state is S.UNKNOWN  # held at start, although the evidence is STOP
    r = judge.judge(FrameFacts(1.05, _ok(), j, views={"a": j}, robot=arm))
    assert r.separation_m is not None
    assert r.required_m is not None
    assert r.separation_m < r.required_m
    assert r.state is S.STOP  # 0.6 m - radii, well inside S_p
    later = judge.judge(FrameFacts(1.09, _ok(), j, views={"a": j}, robot=arm))
    assert later.required_m == pytest.approx(r.required_m + 0.5 * 0.04)  # the arm moved on
    r = judge.judge(FrameFacts(1.2, _ok(), j, views={"a": j}, robot=arm))
    assert r.state is S.UNKNOWN
    assert r.reason == "robot state stale"
    fresh = SafetyJudge(_cfg(robot=robot))
    r = fresh.judge(FrameFacts(0.0, _ok(), j, views={"a": j}))
    assert r.state is S.UNKNOWN
    assert r.reason == "no robot state yet"


def test_zone_set_switch_and_refusal():
    judge = SafetyJudge(_cfg())
    assert judge.zone_set == "run"
    assert judge.set_zone_set("setup") is None
    assert [n for n, _, _ in judge.judge(FrameFacts(0.0, _ok(), None)).zones] == ["cell"]
    assert judge.judge(FrameFacts(0.0, _ok(), None)).zone_set_index == 1
    assert "no zone set 'night'" in (judge.set_zone_set("night") or "")
    assert judge.zone_set == "setup"


# --- resets and robot messages ----------------------------------------------------------
def test_signed_commands_are_checked():
    secret = b"0123456789abcdef-cell7"
    v = CommandVerifier(secret, "cell7")
    now = 1_800_000_000.0

    def req(
        kind: str,
        name: str,
        t: float,
        key: bytes = secret,
        cell: str = "cell7",
        signed_as: str | None = None,
    ) -> str:
        mac = command_mac(key, signed_as or kind, cell, name, t)
        return json.dumps({NAME_FIELD[kind]: name, "t": t, "mac": mac})

    assert v.check("reset", req("reset", "cell", now - 1.0), now).reason == "ok"
    assert v.check("reset", req("reset", "cell", now - 1.0), now).reason == "replay"
    assert v.check("zone-set", req("zone-set", "setup", now), now).reason == "ok"
    # the mac covers the kind and the cell: a reset's mac is no switch, another cell's no use
    as_reset = req("zone-set", "setup", now + 0.5, signed_as="reset")
    assert v.check("zone-set", as_reset, now).reason == "wrong-mac"
    assert v.check("reset", req("reset", "cell", now, cell="cell8"), now).reason == "wrong-mac"
    other = json.loads(req("reset", "cell", now + 0.2))
    other["cell"] = "cell8"
    assert v.check("reset", json.dumps(other), now).reason == "other-cell"
    assert v.check("reset", req("reset", "cell", now, b"wrong-secret-0123"), now).reason == (
        "wrong-mac"
    )
    old = hmac.new(secret, f"cell\n{now:.3f}".encode(), hashlib.sha256).hexdigest()
    assert v.check("reset", json.dumps({"zone": "cell", "t": now, "mac": old}), now).reason == (
        "old mac format"
    )
    assert v.check("reset", req("reset", "cell", now - 9.0), now).reason == "stale"
    assert v.check("reset", "{", now).reason == "malformed"
    assert "field 'zone'" in v.check("reset", '{"t": 1}', now).detail
    assert CommandVerifier(None, "cell7").check("reset", req("reset", "c", now), now).reason == (
        "off"
    )


def test_robot_state_messages_are_parsed_strictly():
    ok = parse_robot_state(
        '{"t": 1.5, "points": [[0,0,0],[0,0,1]], "radii": [0.1], "speed": 0.3}', "robot"
    )
    assert ok.points.shape == (2, 3)
    assert ok.speed_m_s == 0.3
    for bad, field in [
        ('{"t": 1, "points": [[0,0,0]], "radii": []}', "points"),
        ('{"t": 1, "points": [[0,0,0],[1,1,1]], "radii": [0.1, 0.2]}', "radii"),
        ('{"points": [[0,0,0],[1,1,1]], "radii": [0.1]}', "'t'"),
    ]:
        with pytest.raises(ValueError, match=field):
            parse_robot_state(bad, "robot")


# --- bad zone configs ------------------------------------------------------------------
def test_bad_zone_configs_are_named():
    box = {"shape": "box", "min": [0, 0, 0], "max": [1, 1, 1], "level": "protective"}
    data = {
        "cameras": [{"name": "a", "to_world": EYE}],
        "zones": [
            {
                "name": "p",
                "set": "s",
                "level": "protective",
                "shape": "prism",
                "polygon": [[0, 0], [1, 0]],
                "z_min": 0,
                "z_max": 2,
            },
            {
                "name": "bow",
                "set": "s",
                "level": "protective",
                "shape": "prism",
                "polygon": [[0, 0], [2, 2], [2, 0], [0, 1]],
                "z_min": 0,
                "z_max": 2,
            },
            {
                "name": "c",
                "set": "s",
                "level": "warning",
                "shape": "cylinder",
                "center": [0, 0],
                "radius": -1,
                "z_min": 0,
                "z_max": 2,
            },
            {
                "name": "b",
                "set": "s",
                "level": "protective",
                "shape": "box",
                "min": [0, 0, 0],
                "max": [1, -1, 1],
            },
            {"name": "x", "set": "s", "level": "danger", "shape": "sphere"},
            {"name": "h", "set": "s", "hold_ms": "long", **box},
            *({"name": f"z{i}", "set": "big", **box} for i in range(9)),
        ],
        "safety": {"zone_set": "night", "hold_ms": -5},
    }
    with pytest.raises(ConfigError) as e:
        parse_config(data, "cell.toml")
    msg = str(e.value)
    for expected in [
        "zones[0].polygon: expected at least 3 [x, y] points, got [[0, 0], [1, 0]]",
        "zones[1].polygon: expected a simple polygon (edge 0-1 crosses edge 2-3)",
        "zones[2].radius: expected a positive radius (m), got -1",
        "zones[3].max: expected every coordinate above min (a positive size)",
        "zones[4].level: expected 'warning' or 'protective', got 'danger'",
        "zones[4].shape: expected 'box', 'cylinder' or 'prism', got 'sphere'",
        "zones (set 'big'): expected at most 8 zones per set, got 9",
        "safety.zone_set: expected one of the zone sets ['s', 'big'], got 'night'",
        "safety.hold_ms: expected a hold time 0..60000 ms, got -5",
        "zones[5].hold_ms: expected a hold time 0..60000 ms, got 'long'",
    ]:
        assert expected in msg, expected


def test_frozen_frames_make_a_camera_stale():
    from skelfuse.monitoring import CameraMonitor

    m = CameraMonitor(["a", "b"], staleness_s=0.1, frozen_s=0.5)
    frozen = np.full((N_JOINTS, 3), 0.4)
    rng = np.random.default_rng(0)
    for k in range(40):  # 30 Hz for 1.3 s: a's picture never changes, b's does
        t = 100.0 + k / 30
        m.frame("a", t, t + 0.02, frozen)
        m.frame("b", t, t + 0.02, rng.normal(size=(N_JOINTS, 3)))
    now = 100.0 + 39 / 30 + 0.03
    assert m.frozen() == ["a"]
    assert m.states(now) == {"a": "stale", "b": "streaming"}
    assert m.last_t()["a"] == -np.inf
    m.frame("a", now, now + 0.02, frozen + 0.001)  # it moves again
    assert m.frozen() == []
    # nobody in view is not frozen, however long
    for k in range(40):
        m.frame("b", 200.0 + k / 30, 200.0, np.full((N_JOINTS, 3), np.nan))
    assert "b" not in m.frozen()


def test_a_blind_camera_counts_as_stale():
    from skelfuse.monitoring import CameraMonitor

    m = CameraMonitor(["a", "b"], staleness_s=0.1, min_depth_valid=0.2)
    rng = np.random.default_rng(1)
    m.frame("a", 10.0, 10.02, rng.normal(size=(N_JOINTS, 3)), depth_valid=0.05)  # covered
    m.frame("b", 10.0, 10.02, rng.normal(size=(N_JOINTS, 3)), depth_valid=0.9)
    assert m.states(10.05) == {"a": "stale", "b": "streaming"}
    assert m.last_t()["a"] == -np.inf
    m.frame("a", 10.03, 10.05, rng.normal(size=(N_JOINTS, 3)), depth_valid=0.7)  # uncovered
    assert m.states(10.06)["a"] == "streaming"


def test_more_than_one_person_seen_is_unknown():
    from skelfuse.monitoring import CameraMonitor

    m = CameraMonitor(["a", "b"], staleness_s=0.1)
    j = _joints(at=(5.0, 5.0))
    m.frame("a", 1.0, 1.0, j, persons=2)
    m.frame("b", 1.0, 1.0, j, persons=1)
    assert m.crowded(1.05) == ["a"]
    assert m.crowded(1.5) == []  # no longer fresh
    judge = SafetyJudge(_cfg())
    r = judge.judge(FrameFacts(1.05, _ok(), j, views={"a": j, "b": j}, crowded=["a"]))
    assert r.state is S.UNKNOWN
    assert r.fail_safe
    assert "more than one person seen by a" in r.reason


def test_an_extrapolated_root_counts_its_age_in_the_margin():
    """Fresh camera frames (20 ms) but a root last measured 0.3 s ago: the capsules grow by
    the approach speed times the root's age, not the frames'."""
    body = BodyModel()
    j = _joints(at=(0.5, 2.0))
    distance = {}
    for placed_age in (0.0, 0.3):
        judge = SafetyJudge(_cfg(**NO_STRIDE))
        judge.judge(FrameFacts(-1.0, _ok(), j, views={"a": j}))
        r = judge.judge(FrameFacts(0.0, _ok(), j, placed_age_s=placed_age, views={"a": j}))
        distance[placed_age] = min(d for _, _, d in r.zones)
    assert distance[0.0] - distance[0.3] == pytest.approx(
        body.approach_speed_m_s * (0.3 - 0.02), abs=1e-6
    )


def test_a_stale_link_is_counted_as_its_reach_not_as_a_flat_margin():
    """gather_facts: of four extrapolated links, the two extrapolated too long give the
    judge reach balls and no flat margin; the other two count on their joints' chains."""
    stale = np.zeros(8, dtype=bool)
    stale[[Link.LEFT_UPPER_ARM, Link.LEFT_FOREARM]] = True
    frame = FusedFrame(
        t=1.0,
        valid=True,
        joints=_joints(),
        q=np.tile([1.0, 0.0, 0.0, 0.0], (8, 1)),
        lengths=np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25]),
        sources=("a", "a", EXTRAPOLATED, EXTRAPOLATED, EXTRAPOLATED, EXTRAPOLATED, "a", "a"),
        root_source="a",
        root_t=1.0,
        stale_links=stale,
    )
    fuser = Fuser([CameraModel("a", np.eye(4))], IMPROVED)
    facts = gather_facts(1.0, fuser, frame, {"a": 1.0}, 0.1)
    # per joint, the extrapolated links not too long on its chain: the clavicle
    assert facts.extrapolated_links[Joint.RIGHT_WRIST] == 1
    assert facts.extrapolated_links[Joint.LEFT_SHOULDER] == 1
    assert facts.extrapolated_links[Joint.PELVIS] == 0
    assert facts.reach is not None
    anchor, radius = facts.reach
    assert anchor[Joint.LEFT_WRIST] == Joint.LEFT_SHOULDER
    assert radius[Joint.LEFT_WRIST] == pytest.approx(0.55)
    assert anchor[Joint.RIGHT_WRIST] == Joint.RIGHT_WRIST


def test_joints_of_a_body_are_no_farther_apart_than_the_chain_between_them():
    lengths = np.array([0.3, 0.3, 0.2, 0.2, 0.4, 0.3, 0.4, 0.3])
    d = kinematics.chain_distances(lengths, 0.1)
    assert d[Joint.LEFT_WRIST, Joint.RIGHT_WRIST] == pytest.approx(2 * (0.2 + 0.4 + 0.3))
    assert d[Joint.LEFT_HIP, Joint.RIGHT_HIP] == pytest.approx(0.2)
    assert d[Joint.LEFT_HIP, Joint.LEFT_WRIST] == pytest.approx(0.1 + 0.3 + 0.3 + 0.9)
    np.testing.assert_array_equal(d, d.T)
    assert (np.diag(d) == 0).all()


def test_a_leg_whose_hip_is_only_bounded_reaches_the_floor_below_the_anchor():
    """Everything hung from one seen joint: each leg becomes a capsule from that joint
    straight down to the floor, as thick as the hip's bound, so a floor-level zone beside
    the feet is entered, while a high one farther away is not."""
    anchor = np.array([0.0, 0.0, 1.4])
    j = np.tile(anchor, (N_JOINTS, 1))
    reach = (np.full(N_JOINTS, int(Joint.SHOULDER_MID)), np.full(N_JOINTS, 0.6))
    a, b, r = person_capsules(j, BodyModel(), 0.0, reach)
    floor = Box((0.5, -0.2, 0.0), (0.9, 0.2, 0.1))  # 0.5 m aside, at the feet
    assert capsules_to_zone(a, b, r, floor) <= 0.0
    high = Box((1.2, -0.2, 0.0), (1.6, 0.2, 2.0))
    assert capsules_to_zone(a, b, r, high) > 0.0


# --- per-joint margins (issue "availability") ------------------------------------------
def test_each_capsule_takes_the_larger_margin_of_its_two_joints():
    body = BodyModel(stride_margin_m=0.0)  # the legs' stride floor aside
    j = _joints()
    _, _, bare = person_capsules(j, body, 0.0)
    margins = np.full(N_JOINTS, 0.05)
    margins[Joint.RIGHT_WRIST] = 0.4
    _, _, r = person_capsules(j, body, margins)
    grown = np.flatnonzero(~np.isclose(r - bare, 0.05))
    # the right forearm (elbow-wrist) and the right hand (from the wrist) grow by 0.4
    assert len(grown) == 2
    np.testing.assert_allclose((r - bare)[grown], 0.4)
    # a ball round an anchor takes the anchor's margin, not the bounded joint's
    stale = np.zeros(8, dtype=bool)
    stale[Link.RIGHT_UPPER_ARM] = True
    reach = kinematics.reach_bounds(stale, np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25]))
    _, _, r_ball = person_capsules(j, body, margins, reach)
    _, _, r_ball0 = person_capsules(j, body, 0.05, reach)
    np.testing.assert_allclose(r_ball, r_ball0)


def _frame(joints, radius_err, joint_t, t=0.0):
    return FusedFrame(
        t=t,
        valid=True,
        joints=joints,
        q=np.tile([1.0, 0.0, 0.0, 0.0], (8, 1)),
        lengths=np.array([0.4, 0.1, 0.2, 0.2, 0.3, 0.25, 0.3, 0.25]),
        sources=("a",) * 8,
        root_source="a",
        root_t=t,
        joint_err=radius_err,
        joint_t=joint_t,
    )


def test_a_fused_radius_grows_with_its_own_joints_age():
    err = np.full(N_JOINTS, 0.02)
    t = np.zeros(N_JOINTS)
    t[Joint.LEFT_ELBOW] = -0.25  # a stale elbow beside a fresh wrist
    frame = _frame(_joints(), err, t)
    r = frame.radius(0.05)
    assert r[Joint.LEFT_WRIST] == pytest.approx(0.02 + 2.0 * 0.05)
    assert r[Joint.LEFT_ELBOW] == pytest.approx(0.02 + 2.0 * 0.30)
    assert np.isnan(_frame(_joints(), None, None).radius()).all()


def _judged(judge, frame, now, robot=None):
    """The judge's report on ``frame`` at ``now`` (its joints' data 20 ms old), through
    gather_facts as the chain does."""
    fuser = Fuser([CameraModel("a", np.eye(4)), CameraModel("b", np.eye(4))], IMPROVED)
    f = replace(frame, t=now, root_t=now, joint_t=np.full(N_JOINTS, now - 0.02))
    return judge.judge(gather_facts(now, fuser, f, {"a": now, "b": now}, 0.1, robot))


def test_the_judge_inflates_each_joint_by_its_own_radius_never_below_the_base_margin():
    """A person 0.45 m from the protective box with the right hand towards it: CLEAR while
    the fused radii are small (the least margin rules: the zone's distance is the bare
    capsules' minus the base margin and the data age), STOP when the right wrist's radius
    says it may be 0.6 m off."""
    body = BodyModel(stride_margin_m=0.0)  # the legs' stride floor aside
    j = _joints(at=(0.35, -0.5))
    j[Joint.RIGHT_ELBOW] = (0.55, -0.5, 1.2)
    j[Joint.RIGHT_WRIST] = (0.55, -0.5, 0.95)
    a, b, r0 = person_capsules(j, body, 0.0)
    bare = capsules_to_zone(a, b, r0, _cfg(**NO_STRIDE).zones[0].shape)
    reports = {}
    for wrist_err in (0.0, 0.6):
        judge = SafetyJudge(_cfg(**NO_STRIDE))
        err = np.zeros(N_JOINTS)
        err[Joint.RIGHT_WRIST] = wrist_err
        frame = _frame(j, err, np.zeros(N_JOINTS))
        _judged(judge, frame, 0.0)
        reports[wrist_err] = _judged(judge, frame, 1.0)
    least = body.base_margin_m  # above the radii (0 + 2 m/s x 20 ms), camera frames fresh
    assert reports[0.0].zones[0][1] is S.CLEAR
    assert reports[0.0].zones[0][2] == pytest.approx(bare - least, abs=0.005)
    assert reports[0.6].zones[0][1] is S.STOP


def test_separation_takes_z_d_from_the_capsule_that_sets_it():
    """S_p's Z_d is the margin of the capsule nearest its own S_p: a right wrist whose
    radius grows by 0.3 m raises the required separation by 0.3 m."""
    robot = {"source": "zenoh", "reaction_time_s": 0.1, "stopping_time_s": 0.1}
    arm = RobotState(1.0, np.array([[0.55, 1.0, 0.8], [0.55, 1.0, 1.4]]), np.array([0.1]), 0.5)
    j = _joints(at=(0.35, -0.5))
    j[Joint.RIGHT_WRIST] = (0.55, 0.2, 1.1)  # the right hand points at the robot
    required = {}
    for wrist_err in (0.1, 0.4):
        judge = SafetyJudge(_cfg(robot=robot))
        err = np.zeros(N_JOINTS)
        err[Joint.RIGHT_WRIST] = wrist_err
        frame = _frame(j, err, np.zeros(N_JOINTS))
        _judged(judge, frame, 0.98, replace(arm, t=0.98))
        r = _judged(judge, frame, 1.0, arm)
        assert r.required_m is not None
        required[wrist_err] = r.required_m
    # the wrist's radius plus 2 m/s x its 20 ms of age
    assert required[0.4] - required[0.1] == pytest.approx(0.3, abs=1e-6)


def test_a_zone_with_its_own_hold_releases_after_it_and_the_others_after_the_default():
    """zones[].hold_ms: the hold runs from the last evidence of a violation, per zone."""
    cfg = _cfg()
    zones = list(cfg.zones)
    # "cell" (run): 100 ms and no restart interlock; "aisle": the default 500 ms
    zones[0] = replace(zones[0], hold_s=0.1, restart_interlock=False)
    judge = SafetyJudge(replace(cfg, zones=tuple(zones)))
    assert judge.flags.holds == {"cell": 0.1}
    both = {"cell": Evidence(S.STOP, near=True), "aisle": Evidence(S.WARN, near=True)}
    clear = {"cell": Evidence(S.CLEAR), "aisle": Evidence(S.CLEAR)}
    judge.flags.update(-1.0, clear, True)
    judge.flags.update(0.0, clear, True)
    assert judge.flags.update(1.0, both, True) == {"cell": S.STOP, "aisle": S.WARN}
    # evidence of a violation again at 1.05: both holds run from the clear evidence after it
    assert judge.flags.update(1.05, both, True) == {"cell": S.STOP, "aisle": S.WARN}
    assert judge.flags.update(1.14, clear, True) == {"cell": S.STOP, "aisle": S.WARN}
    assert judge.flags.update(1.23, clear, True) == {"cell": S.STOP, "aisle": S.WARN}
    assert judge.flags.update(1.25, clear, True) == {"cell": S.CLEAR, "aisle": S.WARN}
    assert judge.flags.update(1.63, clear, True)["aisle"] is S.WARN
    assert judge.flags.update(1.65, clear, True)["aisle"] is S.CLEAR
    # a reload keeps the holds of the zones it keeps
    again = judge.reconfigured(replace(cfg, zones=tuple(zones)))
    assert not isinstance(again, str)
    assert again.flags.holds == {"cell": 0.1}


def test_zone_hold_ms_is_read_from_the_config():
    data = {
        "cameras": [{"name": "a", "to_world": EYE}],
        "zones": [
            {
                "name": "p",
                "level": "protective",
                "shape": "box",
                "min": [0, 0, 0],
                "max": [1, 1, 1],
                "hold_ms": 150,
            },
            {
                "name": "q",
                "level": "protective",
                "shape": "box",
                "min": [2, 0, 0],
                "max": [3, 1, 1],
            },
        ],
        "safety": {"hold_ms": 400},
    }
    safety = parse_config(data, "cell.toml").safety
    assert [safety.hold_of(z) for z in safety.zones] == [pytest.approx(0.15), pytest.approx(0.4)]


def test_a_joint_without_a_radius_among_known_ones_is_unbounded_not_the_base_margin():
    """A fused wrist whose radius came out NaN: its capsules reach every zone (STOP), not
    the base margin without the data age."""
    j = _joints(at=(5.0, 5.0))  # far from every zone
    err = np.zeros(N_JOINTS)
    err[Joint.RIGHT_WRIST] = np.nan
    judge = SafetyJudge(_cfg())
    frame = _frame(j, err, np.zeros(N_JOINTS))
    _judged(judge, frame, 0.0)
    assert _judged(judge, frame, 1.0).zones[0][1] is S.STOP
    known = _frame(j, np.zeros(N_JOINTS), np.zeros(N_JOINTS))
    judge = SafetyJudge(_cfg())
    _judged(judge, known, 0.0)
    assert _judged(judge, known, 1.0).zones[0][1] is S.CLEAR


def test_people_whose_cameras_disagree_are_judged_at_every_place_until_a_camera_moved():
    """People form: camera b puts person 1 in the box while camera a and the fused skeleton
    put them far away (an occluder's depth): the box is STOP at once, not every zone
    UNKNOWN; only when a and b disagree about every person both see for MOVED_CAMERA_S
    is every zone UNKNOWN (a camera moved); a frame where they agree about a person ends
    it."""
    from skelfuse.safety.judge import MOVED_CAMERA_S, PersonFacts

    judge = SafetyJudge(_cfg())
    far, box = _joints(at=(5.0, 5.0)), _joints(at=(1.5, 0.0))
    two = _joints(at=(5.0, -5.0))

    def facts(t: float, b_view: np.ndarray, other_b: np.ndarray | None = None) -> FrameFacts:
        people = [PersonFacts(1, far, views={"a": far, "b": b_view}, confirmed=True)]
        if other_b is not None:
            people.append(PersonFacts(2, two, views={"a": two, "b": other_b}, confirmed=True))
        return FrameFacts(t, _ok(), None, people=people)

    judge.judge(facts(-1.0, far))
    assert judge.judge(facts(0.0, far)).state is S.CLEAR
    r = judge.judge(facts(0.1, box))
    assert dict((n, s) for n, s, _ in r.zones)["cell"] is S.STOP  # wherever b puts them
    assert r.state is S.STOP
    assert r.persons == 1  # placed twice, counted once
    t = 0.1
    while t < 0.1 + MOVED_CAMERA_S - 0.05:
        t += 0.033
        r = judge.judge(facts(t, box))
        assert r.state is S.STOP
        if t > 0.3:  # a reload mid-intrusion keeps the timer; a zone-set switch is refused
            reloaded = judge.reconfigured(_cfg())
            assert isinstance(reloaded, SafetyJudge)
            judge = reloaded
            assert judge.set_zone_set("setup") is not None  # the box latched its STOP
    r = judge.judge(facts(0.1 + MOVED_CAMERA_S + 0.01, box))
    assert r.state is S.UNKNOWN
    assert "cameras a and b disagree about every person both see" in r.reason
    # they agree about a second person: not a moved camera, person 1 judged at both places
    judge2 = SafetyJudge(_cfg())
    judge2.judge(facts(-1.0, far, two))
    for k in range(40):
        r = judge2.judge(facts(k * 0.033, box, two))
        assert r.state is S.STOP


def test_a_view_vouches_for_a_seen_arm_beyond_a_hidden_shoulder():
    """One camera's view with its pelvis, the right shoulder and elbow hidden, the right
    wrist seen: the wrist is where the camera sees it (within a large adult's reach of the
    pelvis), the hidden joints balls round the pelvis; a wrist read 3 m off (another
    depth) is a ball too. The capsule from the hidden elbow's ball to the seen wrist holds
    the forearm: its middle lies inside."""
    view = _joints()
    view[[Joint.RIGHT_SHOULDER, Joint.RIGHT_ELBOW]] = np.nan
    joints, (anchor, radius) = view_placement(view)
    assert anchor[Joint.RIGHT_WRIST] == Joint.RIGHT_WRIST
    assert radius[Joint.RIGHT_WRIST] == 0.0
    assert anchor[Joint.RIGHT_ELBOW] == Joint.SHOULDER_MID
    assert anchor[Joint.LEFT_WRIST] == Joint.LEFT_WRIST  # the left arm is seen whole
    a, b, r = person_capsules(joints, BodyModel(), 0.0, (anchor, radius))
    true_elbow = np.array([0.3, 0.3, 1.4])  # anywhere the hidden elbow could be
    middle = 0.5 * (true_elbow + joints[Joint.RIGHT_WRIST])
    t = np.clip(
        np.einsum("cd,cd->c", middle - a, b - a)
        / np.maximum(np.einsum("cd,cd->c", b - a, b - a), 1e-12),
        0.0,
        1.0,
    )
    gaps = np.linalg.norm(a + t[:, None] * (b - a) - middle, axis=1) - r
    assert gaps.min() <= 0.0
    off = view.copy()
    off[Joint.RIGHT_WRIST] = joints[Joint.RIGHT_WRIST] + (0.0, 3.0, 0.0)
    _, (anchor2, radius2) = view_placement(off)
    assert anchor2[Joint.RIGHT_WRIST] == Joint.SHOULDER_MID
    assert radius2[Joint.RIGHT_WRIST] > 0.5


def test_a_view_without_a_pelvis_keeps_what_it_sees_and_hangs_the_rest_from_it():
    """No hips seen: the shoulder midpoint vouches for the seen arms (where the camera sees
    them); the hidden pelvis, spine and hips are balls of a large adult's body round it;
    a wrist read 3 m off (another depth) is a ball round its own elbow, the vouched joint
    nearest to it along the body."""
    from skelfuse.safety.judge import _ALONG_BODY_M

    view = _joints()
    hidden = [Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.SPINE]
    view[hidden] = np.nan
    joints, (anchor, radius) = view_placement(view)
    arms = [Joint.LEFT_ELBOW, Joint.RIGHT_ELBOW, Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
    assert (anchor[arms] == arms).all()
    assert (radius[arms] == 0.0).all()
    assert np.array_equal(joints[arms], view[arms])
    assert (anchor[hidden] == Joint.SHOULDER_MID).all()
    assert np.allclose(radius[hidden], _ALONG_BODY_M[Joint.SHOULDER_MID][hidden])
    off = view.copy()
    off[Joint.RIGHT_WRIST] += (0.0, 3.0, 0.0)
    joints2, (anchor2, radius2) = view_placement(off)
    assert anchor2[Joint.RIGHT_WRIST] == Joint.RIGHT_ELBOW
    assert radius2[Joint.RIGHT_WRIST] == _ALONG_BODY_M[Joint.RIGHT_ELBOW][Joint.RIGHT_WRIST]
    assert np.array_equal(joints2[Joint.RIGHT_WRIST], view[Joint.RIGHT_ELBOW])


def test_a_single_form_person_whose_cameras_disagree_is_judged_at_every_place():
    """Single-form lines: the fused person 1.5 m from the box, camera b's view of them
    inside it (its pelvis 2 m from camera a's): STOP at once (judged where b puts them
    too), not a guess; the same views far from every zone: CLEAR until the disagreement
    has lasted MOVED_CAMERA_S, then UNKNOWN."""
    from skelfuse.safety.judge import MOVED_CAMERA_S

    judge = SafetyJudge(_cfg())
    fused = _joints(at=(-0.5, -3.0))
    inside = _joints(at=(1.5, 0.0))
    judge.judge(FrameFacts(-1.0, _ok(), fused, views={"a": fused, "b": fused}))
    r = judge.judge(FrameFacts(0.0, _ok(), fused, views={"a": fused, "b": fused}))
    assert r.zones[0][1] is S.CLEAR
    r = judge.judge(FrameFacts(0.1, _ok(), fused, views={"a": fused, "b": inside}))
    assert r.zones[0][1] is S.STOP
    judge = SafetyJudge(_cfg())
    far_b = _joints(at=(-0.5, -5.0))
    judge.judge(FrameFacts(-1.0, _ok(), fused, views={"a": fused, "b": fused}))
    states = [
        judge.judge(FrameFacts(t, _ok(), fused, views={"a": fused, "b": far_b})).state
        for t in np.arange(0.0, MOVED_CAMERA_S + 0.2, 0.05)
    ]
    assert states[0] is S.CLEAR
    assert states[-1] is S.UNKNOWN


def test_a_cameras_torso_away_from_the_placement_is_judged_where_it_puts_them():
    """A fused person 1.5 m from the protective box; camera b's view of them (no pelvis
    seen, so no two views' pelvises to compare) puts their shoulders inside the box (the
    same rays, another depth): the person is judged there too (STOP), not only where the
    fusion put them; with b's view where the fusion is, CLEAR."""
    from skelfuse.safety.judge import PersonFacts

    judge = SafetyJudge(_cfg())
    fused = _joints(at=(-0.5, -3.0))
    off = _joints(at=(1.5, 0.0))
    for j in (Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.SPINE):
        off[j] = np.nan
    for t, b_view, state in ((-1.0, fused, None), (0.0, fused, S.CLEAR), (0.1, off, S.STOP)):
        people = [PersonFacts(1, fused, views={"a": fused, "b": b_view}, confirmed=True)]
        r = judge.judge(FrameFacts(t, _ok(), None, people=people))
        if state is not None:
            assert r.zones[0][1] is state, t


def test_the_body_model_at_its_least_margin_holds_the_true_trunk_arms_and_stride(mocap_dir):
    """The chain's capsules laid on the true joints, inflated by only the base margin,
    hold every surface point of the simulated person's torso, arms and hands, in the
    benchmarks' synthetic motions and in the real clips (a hand or a torso outside them
    would be a zone entry the chain cannot see), and the legs of a person who walks (a
    stride is the legs' least margin). The head bent off the spine and the legs of dance
    and fast turns are not held at that margin (docs/safety.md, "What the body model
    does not hold"): only the fused radii cover them."""
    from skelfuse.bench.safety import _reach
    from skelfuse.safety.separation import segment_distances
    from skelfuse.sim import tasks
    from skelfuse.sim.body import PersonShape, capsules

    shape, body = PersonShape(), BodyModel()
    trunk_and_arms = [0, 1, 4, 5, 6, 7, 8, 9]  # sim capsules: torso halves, arms, hands
    legs = [10, 11, 12, 13]  # thighs and shanks: held where the person walks
    rng = np.random.default_rng(0)
    motions = [
        tasks.dynamic_task(1, 1, seed=0).window(0, 20 * 60),
        _reach(rng, 2),
        tasks.walk_motion("w", [(-1.0, 1.75), (1.0, 1.2)], [0.5, 0.5], rng),
        *(tasks.bvh_task(p, seed=0) for p in sorted(mocap_dir.glob("*.bvh"))),
    ]
    walking = {"dynamic", "reach_in", "w", "bvh:02_01"}  # 02_01: a walk; the rest dance, turn
    out = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    worst = -np.inf
    for m in motions:
        for k in range(0, m.body.shape[0], 5):
            points = m.body[k]
            a, b, r = person_capsules(points[:N_JOINTS], body, body.base_margin_m)
            caps = capsules(points, shape)
            for ci in trunk_and_arms + (legs if m.name in walking else []):
                p0, p1, radius = caps[ci]
                axis = p0 + np.linspace(0.0, 1.0, 7)[:, None] * (p1 - p0)
                along = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-9)
                tips = np.array([p0 - radius * along, p1 + radius * along])  # the fingertips
                surface = np.vstack([(axis[:, None, :] + radius * out[None]).reshape(-1, 3), tips])
                beyond = (segment_distances(surface, surface, a, b) - r[None, :]).min(axis=1)
                worst = max(worst, float(beyond.max()))
    assert worst <= 0.0, worst

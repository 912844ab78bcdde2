"""Several people, the association core (fusion/people.py): tracks that keep their ids
when people cross, confirmation, loss, ids never reused, ambiguity as doubt, tracker ids
as tie-breakers only."""

from __future__ import annotations

import math
import warnings

import numpy as np

from skelfuse.fusion.people import (
    TORSO,
    PeopleParams,
    PeopleTracker,
    SeenPerson,
    Track,
    _median_apart,
    assignment_doubt,
    predicted_torsos,
    torso_costs,
)
from skelfuse.sim.body import PersonShape, pose
from skelfuse.skeleton import Joint

SHAPE = PersonShape()


def _person(x: float, y: float, rng: np.random.Generator | None = None) -> np.ndarray:
    j = pose(SHAPE, np.array([x, y]), np.pi / 2)[: len(Joint)]
    if rng is not None:
        j = j + rng.normal(0.0, 0.02, j.shape)
    return j


def test_two_people_crossing_keep_their_ids():
    """Two people walk past each other at 1 m/s each, 0.6 m apart, seen by two cameras
    with 2 cm noise: two tracks, each person always the same one, both confirmed."""
    rng = np.random.default_rng(0)
    tracker = PeopleTracker()
    ids: dict[int, set[int]] = {0: set(), 1: set()}
    for k in range(180):
        t = k / 30.0
        a = (-1.5 + t, 1.0)  # left to right
        b = (1.5 - t, 1.6)  # right to left, 0.6 m further
        seen = {
            cam: [SeenPerson(_person(*a, rng)), SeenPerson(_person(*b, rng))][:: 1 - 2 * ci]
            for ci, cam in enumerate(("left", "right"))  # the right camera lists them reversed
        }
        up = tracker.update(t, seen)
        ids[0].add(up.matches[("left", 0)])
        ids[0].add(up.matches[("right", 1)])
        ids[1].add(up.matches[("left", 1)])
        ids[1].add(up.matches[("right", 0)])
        assert up.ambiguous == ()
    assert len(ids[0]) == 1
    assert len(ids[1]) == 1
    assert ids[0] != ids[1]
    assert [k.state for k in tracker.active()] == ["confirmed", "confirmed"]


def test_a_newcomer_is_confirmed_at_once_by_two_cameras_or_after_k_frames_by_one():
    tracker = PeopleTracker(PeopleParams(confirm_frames=3))
    j = _person(0.0, 1.0)
    up = tracker.update(0.0, {"left": [SeenPerson(j)], "right": [SeenPerson(j + 0.01)]})
    assert up.started == (0,)
    assert up.matches == {("left", 0): 0, ("right", 0): 0}  # one person, not two
    assert tracker.tracks[0].state == "confirmed"
    assert tracker.tracks[0].seen_by == ("left", "right")
    solo = PeopleTracker(PeopleParams(confirm_frames=3))
    states = [
        solo.update(k / 30.0, {"left": [SeenPerson(j)]}) and solo.tracks[0].state for k in range(3)
    ]
    assert states == ["tentative", "tentative", "confirmed"]


def test_a_track_unseen_is_lost_then_dropped_and_ids_are_never_reused():
    tracker = PeopleTracker(PeopleParams(lost_timeout_s=1.0))
    j = _person(0.0, 1.0)
    for k in range(5):
        tracker.update(k / 30.0, {"left": [SeenPerson(j)]})
    up = tracker.update(1.0, {"left": []})
    assert up.lost == ()
    up = tracker.update(1.2, {"left": []})
    assert up.lost == (0,)
    assert tracker.active() == []
    up = tracker.update(1.5, {"left": [SeenPerson(j)]})  # back where they were: a new id
    assert up.started == (1,)
    up = tracker.update(2.3, {"left": [SeenPerson(j)]})
    assert up.dropped == (0,)
    assert sorted(tracker.tracks) == [1]


def test_two_people_too_close_to_tell_apart_are_ambiguous():
    tracker = PeopleTracker()
    a, b = _person(0.0, 1.0), _person(0.4, 1.0)
    for k in range(5):
        up = tracker.update(k / 30.0, {"left": [SeenPerson(a), SeenPerson(b)]})
    assert up.ambiguous == ()
    near_a, near_b = _person(0.15, 1.0), _person(0.25, 1.0)  # they close in
    up = tracker.update(5 / 30.0, {"left": [SeenPerson(near_a), SeenPerson(near_b)]})
    assert up.ambiguous == (0, 1)
    assert len(set(up.matches.values())) == 2  # both still followed, neither dropped


def test_a_person_who_fits_two_tracks_is_ambiguous_unless_one_is_clearly_another_persons():
    """One camera's person fitting two tracks within 15 cm is doubt, unless another person
    of the same frame fits one of them better by more than that (the track is theirs, so
    the first can only be the other: a passer-by 0.27 / 0.36 m from two tracks while the
    worker fits the first within 5 mm, four cameras, made the zones near both UNKNOWN).
    Either closer than that, or no other person: doubt, as before."""
    tracker = PeopleTracker()
    torso = _person(0.0, 1.0)[TORSO]
    tracks = [Track(k, "confirmed", torso, 0.0, np.zeros(3), 0.0) for k in (3, 4)]
    never = 1e6  # outside the gate
    assert tracker._ambiguous(np.array([[0.273, 0.355], [0.005, never]]), tracks) == set()
    assert tracker._ambiguous(np.array([[0.273, 0.355]]), tracks) == {3, 4}
    assert tracker._ambiguous(np.array([[0.10, 0.20], [0.05, never]]), tracks) == {3, 4}


def test_a_second_best_assignment_within_the_margin_is_doubt():
    """The issue's rule, whole: another assignment within ``ambiguity_m`` of the best puts
    every track whose person differs in doubt. Person A fits track 4 best (0.23) but person
    B fits it better (0.13), so A goes to track 5 (0.42), while track 3 fits A within 6 cm
    of that (0.48): A is 3 or 5, nobody can say. Comparing each person's costs with their
    own best fit (a track taken by somebody else) missed it and named only track 4."""
    tracker = PeopleTracker()
    torso = _person(0.0, 1.0)[TORSO]
    tracks = [Track(k, "confirmed", torso, 0.0, np.zeros(3), 0.0) for k in (3, 4, 5)]
    never = 1e6
    cost = np.array([[0.48, 0.23, 0.42], [never, 0.13, never]])
    assert assignment_doubt(cost, 0.15) == {0, 2}
    assert {3, 5} <= tracker._ambiguous(cost, tracks)
    # 15 cm or more between the two: the best stands alone
    assert assignment_doubt(np.array([[0.58, 0.23, 0.42], [never, 0.13, never]]), 0.15) == set()
    # two people who swap at a cost within the margin; three who shift round
    swap = np.array([[0.10, 0.20], [0.18, 0.15]])
    assert assignment_doubt(swap, 0.15) == {0, 1}
    shift = np.array([[0.0, 0.04, never], [never, 0.0, 0.04], [0.04, never, 0.0]])
    assert assignment_doubt(shift, 0.15) == {0, 1, 2}
    assert assignment_doubt(shift, 0.1) == set()
    # a new person is dear: "A is new and B takes A's track" is no rival of A's match
    assert assignment_doubt(np.array([[0.10], [0.40]]), 0.15) == set()
    assert assignment_doubt(np.array([[0.10], [0.20]]), 0.15) == {0}
    assert assignment_doubt(np.zeros((2, 0)), 0.15) == set()


def test_people_who_all_fit_all_tracks_alike_are_all_doubt_without_walking_every_permutation():
    """A camera listing 16 people at one spot (broken or hostile) against 16 tracks there:
    16! assignments tie. The walk stops at its budget and names every track with a rival
    (the daemon's loop goes on; the zones near them UNKNOWN), as it does within it."""
    assert assignment_doubt(np.zeros((16, 16)), 0.15) == set(range(16))
    never = 1e6
    # a budget too small for the walk: every contested track, and none uncontested
    cost = np.array([[0.0, 0.3, never], [0.3, 0.0, never], [never, never, 0.0]])
    assert assignment_doubt(cost, 0.15, budget=1) == {0, 1}
    assert assignment_doubt(cost, 0.15) == set()  # the walk itself: 0.6 m apart, no doubt


def test_a_cameras_tracker_id_breaks_a_tie_and_never_overrides_geometry():
    tracker = PeopleTracker()
    left, right = _person(-0.3, 1.0), _person(0.3, 1.0)
    for k in range(3):
        tracker.update(k / 30.0, {"cam": [SeenPerson(left, hint=7), SeenPerson(right, hint=9)]})
    tie = _person(0.0, 1.0)  # as far from both tracks
    up = tracker.update(3 / 30.0, {"cam": [SeenPerson(tie, hint=9)]})
    assert up.matches[("cam", 0)] == 1
    up = tracker.update(4 / 30.0, {"cam": [SeenPerson(_person(-0.3, 1.0), hint=9)]})
    assert up.matches[("cam", 0)] == 0  # the hint says 9, the torso says the left track


def test_a_person_without_a_torso_starts_no_track():
    tracker = PeopleTracker()
    hand = np.full((len(Joint), 3), np.nan)
    hand[Joint.RIGHT_WRIST] = (0.0, 1.0, 1.0)
    up = tracker.update(0.0, {"left": [SeenPerson(hand)]})
    assert up.matches == {}
    assert tracker.tracks == {}


def test_a_view_read_at_the_wrong_depth_still_matches_its_track_when_rays_are_weighed():
    """A depth camera places a joint well across its ray and badly along it (a joint read
    at an occluder's or the background's depth): with the camera's centre given, a view
    1 m off along the ray is still its person's track; without it, a stranger."""
    camera = np.array([0.0, -0.5, 1.5])
    j = _person(0.0, 2.0)
    ray = j[Joint.PELVIS] - camera
    off = j + ray / np.linalg.norm(ray)  # everything 1 m further along the pelvis ray
    weighed, plain = PeopleTracker(), PeopleTracker()
    for tracker in (weighed, plain):
        for k in range(3):
            tracker.update(k / 30.0, {"cam": [SeenPerson(j)]}, {"cam": camera})
    up = weighed.update(3 / 30.0, {"cam": [SeenPerson(off)]}, {"cam": camera})
    assert up.started == ()
    assert up.matches == {("cam", 0): 0}
    up = plain.update(3 / 30.0, {"cam": [SeenPerson(off)]})
    assert up.started == (1,)


def test_one_frame_at_an_occluders_depth_starts_no_second_track():
    """A camera's person first read at the robot's depth (its torso on the arm in front),
    the next frame at their own, on the same rays and under the same tracker id: one
    track, placed anew where the person is. Another tracker id, or a view off the rays,
    is somebody else."""
    camera = np.array([0.5, -0.3, 1.5])
    j = _person(-1.9, 1.9)
    ray = j - camera
    on_robot = camera + 0.25 * ray  # the same pixels, a quarter of the depth
    for hint, person, new in ((0, j, False), (1, j, True), (0, _person(0.5, 1.9), True)):
        tracker = PeopleTracker()
        tracker.update(0.0, {"right": [SeenPerson(on_robot, hint=0)]}, {"right": camera})
        up = tracker.update(1 / 30.0, {"right": [SeenPerson(person, hint=hint)]}, {"right": camera})
        assert (up.started != ()) is new, hint
        if not new:
            assert up.matches == {("right", 0): 0}
            np.testing.assert_allclose(tracker.tracks[0].torso[0], person[Joint.PELVIS])


def test_a_followed_persons_view_at_an_occluders_depth_is_theirs_and_moves_nothing():
    """A confirmed person whom camera "right" follows under its tracker id 0 is seen by
    it a moment later with the torso on the robot arm in front of them (a quarter of the
    depth, on the same rays) while the other camera sees them where they are: the view is
    theirs (no new track, so nobody is lost when it goes), marked absorbed, and their
    place stays where it was."""
    camera = np.array([0.5, -0.3, 1.5])
    j = _person(-1.9, 1.9)
    tracker = PeopleTracker()
    for k in range(4):
        tracker.update(k / 30.0, {"right": [SeenPerson(j, hint=0)]}, {"right": camera})
    assert tracker.tracks[0].state == "confirmed"
    before = tracker.tracks[0].torso.copy()
    ghost = camera + 0.25 * (j - camera)
    up = tracker.update(4 / 30.0, {"right": [SeenPerson(ghost, hint=0)]}, {"right": camera})
    assert up.started == ()
    assert up.matches == {("right", 0): 0}
    assert up.absorbed == {("right", 0)}
    np.testing.assert_allclose(tracker.tracks[0].torso, before)


def test_a_hip_read_on_the_robot_arm_by_a_camera_new_to_the_person_is_theirs():
    """A passer-by followed by camera "side" (known there by a shoulder) is seen for the
    first time by camera "right" with one hip only, read on the robot arm between them:
    on the rays through where the person is, it is that person at another depth (no third
    person, whom the zones would wait for when the reading goes), whichever tracker id
    the new camera gives, since it never named the track (or named it so, not lately). A
    camera that named the track otherwise, a track seen by nobody lately, two tracks on
    those rays, or a hip off the rays, is somebody else."""
    right, side = np.array([0.55, -0.25, 1.55]), np.array([1.6, 1.0, 2.0])
    j = _person(-1.9, 1.87)
    shoulder_only = np.where(
        np.isin(np.arange(len(Joint)), [Joint.RIGHT_SHOULDER])[:, None], j, np.nan
    )
    on_arm = np.full_like(j, np.nan)
    on_arm[Joint.LEFT_HIP] = right + 0.45 * (j[Joint.LEFT_HIP] - right)  # the arm in front
    off_rays = np.full_like(j, np.nan)
    off_rays[Joint.LEFT_HIP] = [0.6, 0.9, 1.0]

    def first_view_by_right(
        hip_view: np.ndarray, told: int | None, late: float, twin: bool
    ) -> bool:
        tracker = PeopleTracker()
        tracker.update(0.0, {"side": [SeenPerson(shoulder_only, hint=0)]}, {"side": side})
        if twin:  # a second track on the same rays, farther along them
            far = _person(-3.3, 3.1)
            tracker.update(
                0.01,
                {"side": [SeenPerson(shoulder_only, hint=0), SeenPerson(far, hint=1)]},
                {"side": side},
            )
        if told is not None:
            tracker.tracks[0].hints["right"] = told
        t = 0.02 + late
        up = tracker.update(t, {"right": [SeenPerson(hip_view, hint=5)]}, {"right": right})
        return up.started == () and up.matches == {("right", 0): 0}

    assert first_view_by_right(on_arm, None, 0.0, False)
    assert not first_view_by_right(on_arm, 7, 0.0, False)  # the camera named them otherwise
    assert first_view_by_right(on_arm, 5, 0.0, False)  # so, though not lately
    assert not first_view_by_right(on_arm, None, 0.5, False)  # nobody saw the track lately
    assert not first_view_by_right(off_rays, None, 0.0, False)
    assert first_view_by_right(on_arm, None, 0.0, True) is False  # whose: unknown


def test_torso_distances_take_the_median_of_the_joints_seen_in_both():
    """The association's distance is the median over the torso joints that both the person
    and the track have, whatever their number (odd, even, none): as numpy's nanmedian,
    inf where no joint is shared, and a track at rest is predicted where it stands."""
    rng = np.random.default_rng(3)
    people = rng.normal(0.0, 1.0, (4, 5, 3))
    tracks = rng.normal(0.0, 1.0, (3, 5, 3))
    people[0, 1:] = np.nan  # one joint shared
    people[1, :2] = np.nan  # three
    tracks[1, 4] = np.nan  # two or four with track 1
    people[3] = np.nan  # none
    d = torso_costs(people, tracks)
    distances = np.linalg.norm(tracks[None] - people[:, None], axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the row with no joint: an all-NaN slice
        expected = np.nanmedian(distances, axis=-1)
    assert np.allclose(d[:3], expected[:3], rtol=0, atol=1e-12)
    assert np.isinf(d[3]).all()
    # one pair at a time in plain floats (the duplicate check): the same distances
    for r in range(4):
        for c in range(3):
            one = _median_apart(people[r].tolist(), tracks[c].tolist())
            assert one == d[r, c] or abs(one - d[r, c]) < 1e-12, (r, c)
    resting = Track(0, "confirmed", tracks[0], 1.0, np.zeros(3), 1.0)
    fast = Track(1, "confirmed", tracks[0], 1.0, np.array([4.0, 0.0, 0.0]), 1.0)
    ahead = predicted_torsos([resting, fast], 1.5, 2.0)
    assert np.array_equal(ahead[0], tracks[0])
    assert np.allclose(ahead[1] - tracks[0], [1.0, 0.0, 0.0])  # capped at 2 m/s for 0.5 s


def test_a_person_hidden_for_a_second_who_stopped_keeps_their_id():
    """Walking at 1 m/s, then hidden for 1.2 s during which they stop: their track is
    predicted along its velocity for ``predict_horizon_s`` only, so seen again where
    they stopped they are the same person (carried on at 1 m/s for the whole gap, the
    prediction lay 1.2 m ahead, outside the gate, and they got a new id)."""
    for horizon, same in ((0.5, True), (math.inf, False)):
        tracker = PeopleTracker(PeopleParams(predict_horizon_s=horizon))
        for k in range(30):
            t = k / 30.0
            tracker.update(t, {"left": [SeenPerson(_person(t, 1.0))], "right": []})
        tracker.update(1.0 + 1.2, {"left": [SeenPerson(_person(1.0, 1.0))]})
        assert (tracker.ids_used == 1) is same, horizon


def test_a_person_read_off_the_one_in_front_starts_no_track():
    """A camera's second person whose torso joints lie on the first one's body (hidden
    behind them: their depth is the front one's) starts no track; one standing beside
    (0.6 m) does."""
    tracker = PeopleTracker()
    front = _person(0.0, 1.0)
    for k in range(5):
        tracker.update(k / 30.0, {"left": [SeenPerson(front)]})
    ghost = front + np.array([0.1, 0.0, 0.05])  # their pixels on the front one's body
    ghost[[Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]] = np.nan  # only part of them
    up = tracker.update(5 / 30.0, {"left": [SeenPerson(front), SeenPerson(ghost)]})
    assert up.started == ()
    assert ("left", 1) not in up.matches  # left to the judge as a stray
    beside = _person(0.6, 1.0)
    up = tracker.update(6 / 30.0, {"left": [SeenPerson(front), SeenPerson(beside)]})
    assert len(up.started) == 1


def _only(joints: np.ndarray, keep: list[Joint]) -> np.ndarray:
    out = np.full_like(joints, np.nan)
    out[keep] = joints[keep]
    return out


def test_two_views_of_one_torso_that_share_no_joint_are_one_person_unsure_who():
    """A passer-by whom one camera has seen by the shoulders only (the hips behind the
    table) and another camera sees by the hips only: no torso joint in common, so no
    distance along the body; standing over each other they are the one track (today's
    second track on them counted a person more, and its loss left the zones waiting for
    somebody who never was), the match flagged ambiguous (who is who is less sure).
    The hips a metre away on the floor are somebody else: a track of their own."""
    shoulders = [Joint.SHOULDER_MID, Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]
    hips = [Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP]
    for x, same in ((0.0, True), (1.0, False)):
        tracker = PeopleTracker()
        for k in range(3):
            tracker.update(k / 30.0, {"a": [SeenPerson(_only(_person(0.0, 1.9), shoulders))]})
        (track,) = tracker.active()
        assert not np.isfinite(track.torso[np.isin(TORSO, hips)]).any()
        up = tracker.update(0.1, {"b": [SeenPerson(_only(_person(x, 1.9), hips))]})
        if same:
            assert up.matches[("b", 0)] == track.id
            assert up.started == ()
            assert up.ambiguous == (track.id,)
        else:
            assert up.matches[("b", 0)] != track.id
            assert len(up.started) == 1


def _walk(tracker: PeopleTracker, t0: float, t1: float, x0: float, v: float, **kw) -> dict:
    """One camera sees one person walking along x at ``v`` from ``x0`` at ``t0``, 30 Hz;
    returns the last update's matches. ``kw``: SeenPerson's (``hint``), and ``hide`` a
    list of joints the camera is not sure of (NaN)."""
    hide = kw.pop("hide", [])
    up = None
    for k in range(round((t1 - t0) * 30)):
        t = t0 + k / 30.0
        joints = _person(x0 + v * (t - t0), 1.0)
        joints[hide] = np.nan
        up = tracker.update(t, {"cam": [SeenPerson(joints, **kw)]})
    assert up is not None
    return up.matches


def test_a_person_who_turned_back_while_hidden_keeps_their_track_by_the_cameras_id():
    """Seen walking +x at 1 m/s for 1 s, hidden 1.6 s, seen again 1.3 m short of where
    the track was carried (they turned back): beyond the geometric gate (1 m), within
    what a person walks in the time; the camera's tracker id saying it is them keeps the
    id. Without that id, or with another, a new track; and never beyond 2 m."""
    for hint, x, same in ((5, 0.3, True), (None, 0.3, False), (6, 0.3, False), (5, -1.0, False)):
        tracker = PeopleTracker()
        (first,) = _walk(tracker, 0.0, 1.0, 0.0, 1.0, hint=5).values()
        # carried at most 0.5 s past the last view (predict_horizon_s): x = 1.5
        (again,) = _walk(tracker, 2.6, 2.7, x, 0.0, hint=hint).values()
        assert (again == first) is same, (hint, x)


def test_a_tracks_torso_joints_no_camera_sees_walk_with_the_ones_it_sees():
    """Seen whole, then for 2 s by the shoulders only (the hips behind a table) while
    walking at 1 m/s: the hips the track keeps move with the shoulders (left where they
    were last seen, they lay 2 m behind the walker and the torso no longer fitted them)."""
    tracker = PeopleTracker()
    _walk(tracker, 0.0, 0.5, 0.0, 1.0)
    hips = [Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.PELVIS]
    _walk(tracker, 0.5, 2.5, 0.5, 1.0, hide=hips)
    (track,) = tracker.active()
    truth = _person(0.5 + 1.0 * (2.5 - 1 / 30 - 0.5), 1.0)[TORSO]
    off = np.linalg.norm(track.torso - truth, axis=1)
    assert off.max() < 0.15

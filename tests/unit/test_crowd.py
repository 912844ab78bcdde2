"""Several people through the one safety chain (people-form lines, fusion/crowd.py): each
person fused and judged, a passer-by no longer stops the cell, a person hidden inside a
zone holds it whatever happens to the ids, and every doubt of the association (too many
people, too close to tell apart, one person seen twice, a person without a pelvis) makes
zones UNKNOWN, never CLEAR."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from test_chain import Person, S, _cfg, _zone

from skelfuse.config import load_config
from skelfuse.errors import InputError
from skelfuse.observation import parse_observation
from skelfuse.safety.chain import SafetyChain, Verdict
from skelfuse.sim.cell import SimCell, simulate
from skelfuse.sim.tasks import dynamic_task, passer_by
from skelfuse.skeleton import Joint

ROOT = Path(__file__).resolve().parents[2]
Scene = Callable[[float], dict[str, list[np.ndarray]]]


def _line(t: float, camera: str, people: list[np.ndarray], n: int = 1):
    body = {
        "t": t,
        "camera": camera,
        "people": [
            {"joints": {j.key: (None if np.isnan(p[j]).any() else p[j].tolist()) for j in Joint}}
            for p in people
        ],
    }
    return parse_observation(json.dumps(body), "test", n)


def _run(chain: SafetyChain, scene: Scene, t0: float, t1: float) -> list[tuple[float, Verdict]]:
    """Both cameras' people-form lines at 30 Hz from t0 to t1, a verdict after each."""
    out = []
    for t in np.arange(t0, t1, 1 / 30):
        for camera, people in scene(float(t)).items():
            chain.observe(_line(float(t), camera, people), float(t))
            out.append((float(t), chain.verdict(float(t), float(t))))
    return out


def _both(*people: np.ndarray) -> dict[str, list[np.ndarray]]:
    return {"a": list(people), "b": list(people)}


def test_a_second_person_outside_every_zone_leaves_the_cell_clear():
    """Two people 1.2 m apart, both outside the zone: CLEAR once held (today's single form
    made it UNKNOWN), two confirmed people, each with their own fused skeleton."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    runs = _run(chain, lambda t: _both(person.at(0.0), person.at(1.2)), 0.0, 4.0)
    t, last = runs[-1]
    assert last.report.state is S.CLEAR
    assert last.report.persons == 2
    persons = chain.persons(t)
    assert [(p.id, p.state, p.frame.valid) for p in persons] == [
        (1, "confirmed", True),
        (2, "confirmed", True),
    ]
    gap = persons[1].frame.joints[Joint.PELVIS] - persons[0].frame.joints[Joint.PELVIS]
    assert abs(gap[0] - 1.2) < 0.05
    assert {v.report.state for t, v in runs if t >= 1.0} == {S.CLEAR}


def test_each_person_is_judged_and_the_zone_names_who_is_in_it():
    """One person walks into the zone while the other stays out: STOP, the zone lists the
    one inside; the distance is the nearest person's."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0), person.at(-1.0)), 0.0, 3.0)
    runs = _run(chain, lambda t: _both(person.at(3.0), person.at(-1.0)), 3.0, 5.0)
    report = runs[-1][1].report
    assert report.state is S.STOP
    assert report.zones[0][2] == 0.0
    inside = chain.persons(runs[-1][0])
    ids = {p.id for p in inside if abs(p.frame.joints[Joint.PELVIS][0] - 3.0) < 0.2}
    assert report.zone_persons == (tuple(sorted(ids)),)
    assert report.to_dict()["zones"][0]["persons"] == sorted(ids)


def test_a_newcomer_seen_by_one_camera_is_stopped_at_once_inside_a_zone():
    """Person 2 appears inside the zone, seen by camera a only: their track is tentative
    and not fused, yet the zone is STOP from the first frame that sees them (placed by
    that camera's view with the degraded margin)."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0)), 0.0, 3.0)
    runs = _run(
        chain, lambda t: {"a": [person.at(0.0), person.at(3.0)], "b": [person.at(0.0)]}, 3.0, 3.05
    )
    states = [v.report.state for _, v in runs]
    assert states[0] is S.STOP
    assert set(states) == {S.STOP}


def test_a_person_hidden_inside_a_zone_holds_it_though_somebody_else_is_seen():
    """Person A inside the zone is hidden from both cameras while person B stays in view far
    away: the zone stays UNKNOWN (lost inside; B being seen says nothing of A) until as
    many people are placed again, here A back outside under a new id; then CLEAR."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    _run(chain, lambda t: _both(person.at(3.0), person.at(0.0)), 0.0, 3.0)
    hidden = _run(chain, lambda t: _both(person.at(0.0)), 3.0, 8.0)  # A's track lost, dropped
    assert S.CLEAR not in {v.report.state for _, v in hidden}
    assert {v.report.state for t, v in hidden if t > 3.5} == {S.UNKNOWN}
    assert "lost from view in or near z" in hidden[-1][1].report.reason
    assert [p.id for p in chain.persons(hidden[-1][0])] == [2]  # A's track dropped
    back = _run(chain, lambda t: _both(person.at(0.0), person.at(1.5)), 8.0, 10.0)
    assert back[-1][1].report.state is S.CLEAR


def _stranger_while_hidden(
    chain: SafetyChain,
    reason: str,
    hidden_s: float,
    meanwhile: Callable[[], None] = lambda: None,
) -> list[tuple[float, Verdict]]:
    """Person A inside zone z (x = 3) and B (x = 0) in view for 3 s; A hidden for
    ``hidden_s`` (``meanwhile`` done at its end: a reload); then C walks into view at
    x = -3, 6 m from A's place, for 2 s: every verdict UNKNOWN, naming ``reason``; then A
    seen walking out (x = 1.8): CLEAR. Returns the verdicts while C is in view."""
    person = Person()
    _run(chain, lambda t: _both(person.at(3.0), person.at(0.0)), 0.0, 3.0)
    t = 3.0 + hidden_s
    _run(chain, lambda t: _both(person.at(0.0)), 3.0, t)  # A hidden inside
    meanwhile()
    stranger = _run(chain, lambda t: _both(person.at(0.0), person.at(-3.0)), t, t + 2.0)
    assert {v.report.state for _, v in stranger} == {S.UNKNOWN}
    assert reason in stranger[-1][1].report.reason
    back = _run(
        chain, lambda t: _both(person.at(0.0), person.at(-3.0), person.at(1.8)), t + 2.0, t + 4.0
    )
    assert back[-1][1].report.state is S.CLEAR
    return stranger


def test_a_newcomer_far_away_does_not_stand_in_for_a_person_hidden_inside():
    """Person A is hidden inside the zone while B stays in view; C walks into view 6 m
    from the zone 1 s later: as many people are placed as before, but C cannot have
    walked out of the zone in that time, so the zone waits on for A (before, it read CLEAR
    within a third of a second while A was inside). A seen again, walking out of the
    zone, releases it."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    stranger = _stranger_while_hidden(chain, "lost from view in or near z", 1.0)
    assert stranger[-1][1].report.persons == 2


def test_more_people_than_max_people_make_every_zone_unknown():
    cfg = _cfg([_zone("z", "run", 5.0, latch=False)], fusion={"max_people": 2})
    chain = SafetyChain(cfg)
    person = Person()
    runs = _run(chain, lambda t: _both(person.at(0.0), person.at(1.0), person.at(-1.0)), 0.0, 1.0)
    report = runs[-1][1].report
    assert {v.report.state for _, v in runs} == {S.UNKNOWN}
    assert "max_people = 2" in report.reason
    assert "camera a sees 3" in report.reason


def test_sixteen_people_at_one_spot_make_every_zone_unknown_and_the_loop_goes_on():
    """Both cameras list 16 people at one spot (the most a line may hold): tracks start on
    at most max_people + 1 of them (each active track's fuser steps on every frame), and
    every later frame's assignment ties many ways. Every verdict is UNKNOWN (too many
    people), the chain answers every frame in well under a frame's time, and once the
    cameras show the one person again the flood's tracks age out: no verdict CLEAR while
    the person stands in the zone."""
    import time

    cfg = _cfg([_zone("z", "run", 0.0, latch=False)])
    chain = SafetyChain(cfg)
    person = Person()
    start = time.perf_counter()  # a fresh reading each frame (one that never changes: frozen)
    runs = _run(chain, lambda t: _both(*[person.at(0.0)] * 16), 0.0, 1.0)
    per_verdict = (time.perf_counter() - start) / len(runs)
    assert {v.report.state for _, v in runs} == {S.UNKNOWN}
    assert all("max_people = 4" in v.report.reason for _, v in runs)
    assert len(chain.crowd.tracker.active()) == 5  # max_people + 1: still "more followed"
    assert per_verdict < 0.1  # a hang would never end; 16! ties walked in full would
    after = _run(chain, lambda t: _both(person.at(0.0)), 1.0, 4.0)
    assert S.CLEAR not in {v.report.state for _, v in after}
    assert after[-1][1].report.state is S.STOP  # the flood's tracks lost: the person judged


def test_two_people_too_close_to_tell_apart_make_the_zones_near_them_unknown():
    """Two people 0.2 m apart beside one zone, a far zone elsewhere: the near zone UNKNOWN
    (who is who is a guess), the far one CLEAR."""
    chain = SafetyChain(
        _cfg([_zone("near", "run", 1.2, latch=False), _zone("far", "run", -4.0, latch=False)])
    )
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0), person.at(-1.6)), 0.0, 3.0)
    close = _run(chain, lambda t: _both(person.at(0.0), person.at(0.15)), 3.0, 3.5)
    report = close[-1][1].report
    states = dict((n, s) for n, s, _ in report.zones)
    assert states["near"] is S.UNKNOWN
    assert states["far"] is S.CLEAR
    assert "too close to tell apart" in report.reason


def test_one_camera_that_moved_places_its_people_twice_and_the_cell_goes_unknown():
    """Camera b's extrinsics are 0.8 m off: its view of the one person starts a second
    track that no camera shares; near zones UNKNOWN at once, every zone within a second
    and a half (named), never CLEAR meanwhile near them."""
    chain = SafetyChain(_cfg([_zone("z", "run", 4.0, latch=False)]))
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0)), 0.0, 3.0)
    moved = _run(chain, lambda t: {"a": [person.at(0.0)], "b": [person.at(0.8)]}, 3.0, 5.0)
    report = moved[-1][1].report
    assert report.state is S.UNKNOWN
    assert "no camera sees both" in report.reason


def test_a_person_seen_without_a_pelvis_is_hung_from_what_was_seen():
    """A newcomer whose hips no camera is sure of (only the shoulders and arms seen): the
    arms are where the camera sees them (within a large adult's body of the shoulder
    midpoint), the hidden hips balls of a large adult's reach, 0.8 m, round the shoulder
    midpoint, with the torso's radius 0.16 m and the margins 0.1 m. The zone 0.9 m away
    STOPs; the one 2 m away is 2 - 1.06 = 0.94 m off (0.69 m while the seen wrists too
    were balls round the shoulder midpoint) and CLEAR."""
    chain = SafetyChain(
        _cfg([_zone("near", "run", 3.4, latch=False), _zone("far", "run", 4.5, latch=False)])
    )
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0)), 0.0, 3.0)
    torso_only = person.at(2.0)
    for j in (Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP, Joint.SPINE):
        torso_only[j] = np.nan
    runs = _run(
        chain, lambda t: {"a": [person.at(0.0), torso_only.copy()], "b": [person.at(0.0)]}, 3, 3.5
    )
    report = runs[-1][1].report
    states = {n: s for n, s, _ in report.zones}
    assert states == {"near": S.STOP, "far": S.CLEAR}
    assert 0.92 < report.zones[1][2] < 0.96  # 2 m less the hips' bound, 1.06 m
    assert {v.report.zones[0][1] for _, v in runs} == {S.STOP}


def test_every_person_of_a_people_form_line_is_held_to_the_cell_bounds():
    """A second person outside the cell bounds refuses the whole line, named, however good
    the first."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0)]))
    person = Person()
    far = person.at(1.2)
    far[Joint.LEFT_WRIST] = (1e6, 0.0, 1.0)
    assert chain.observe(_line(0.0, "b", [person.at(0.0), far], 2), 0.0) is None
    assert chain.refused[("camera b", "out-of-bounds")] == 1
    assert "people[1].joints.left_wrist" in chain.last_refusal


def test_three_people_in_the_simulated_cell_keep_their_ids_and_nobody_is_doubled():
    """The simulated cell with a worker at the table and two people crossing behind them
    (hiding each other and the worker from the cameras in the ray cast): three tracks,
    one per person the whole time (each true person matched by hindsight to one id),
    each fused with wrists near their own truth."""
    cfg = load_config(ROOT / "config" / "skelfuse.toml")
    motion = dynamic_task(1, 1, seed=0).window(0, 8 * 60)
    others = [passer_by(k, motion.times.size) for k in (1, 2)]
    run = simulate(motion, SimCell(), ["mediapipe_2d"], ["improved"], others=others)
    run = run[("mediapipe_2d", "improved")]
    assert {len(o.people or ()) for o in run.observations} >= {2, 3}
    chain = SafetyChain(cfg)
    ids: dict[int, set[int]] = {0: set(), 1: set(), 2: set()}
    errors = []
    for obs, truth in zip(run.observations, run.people_truth, strict=True):
        chain.observe(obs, obs.t)
        for person in chain.persons(obs.t):
            if person.state != "confirmed" or not person.frame.valid:
                continue
            pelvis = person.frame.joints[Joint.PELVIS]
            who = int(np.argmin([np.linalg.norm(tr[Joint.PELVIS] - pelvis) for tr in truth]))
            ids[who].add(person.id)
            w = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
            vouched = person.frame.vouched()[w]
            e = np.linalg.norm(person.frame.joints[w] - truth[who][w], axis=1)[vouched]
            errors.extend(e.tolist())
    assert [len(ids[k]) for k in range(3)] == [1, 1, 1]
    assert len(set().union(*ids.values())) == 3
    assert sorted(chain.crowd.tracker.tracks) == sorted(set().union(*ids.values()))
    assert np.median(errors) < 0.08


def test_a_reload_that_restarts_fusion_keeps_the_lost_person_and_never_reuses_an_id():
    """Person 1 hidden inside the zone when a reload restarts the fusion (new tracks, new
    fusers): the zone still waits for them; the people seen afterwards get new ids, none
    used before in the run."""
    cfg = _cfg([_zone("z", "run", 3.0, latch=False)])
    chain = SafetyChain(cfg)
    person = Person()
    _run(chain, lambda t: _both(person.at(3.0), person.at(0.0)), 0.0, 3.0)
    before = {p.id for p in chain.persons(3.0)}
    assert before == {1, 2}
    _run(chain, lambda t: _both(person.at(0.0)), 3.0, 3.5)  # person at 3.0 hidden
    assert chain.reconfigure(cfg, restart_fusion=True) is None
    runs = _run(chain, lambda t: _both(person.at(0.0)), 3.5, 5.0)
    assert {v.report.state for _, v in runs} == {S.UNKNOWN}
    assert "lost from view in or near z" in runs[-1][1].report.reason
    after = {p.id for p in chain.persons(5.0)}
    assert after
    assert not after & before


def test_after_a_reload_that_restarts_fusion_a_newcomer_far_away_stands_in_for_nobody():
    """Person A hidden inside the zone when a reload restarts the fusion: B, seen all
    along, comes back under a new id (where B was: B again) and C walks into view 6 m from
    the zone (where A cannot be): the zone waits for A; A seen walking out releases it.
    Where each person was last placed survives the reload (without it, anybody placed
    anew could have been anybody)."""
    cfg = _cfg([_zone("z", "run", 3.0, latch=False)])
    chain = SafetyChain(cfg)

    def reload() -> None:
        assert chain.reconfigure(cfg, restart_fusion=True) is None

    _stranger_while_hidden(chain, "lost from view in or near z", 0.5, reload)


def test_a_reload_that_drops_the_zone_a_person_hides_in_lets_no_stranger_stand_in():
    """Person A hidden inside zone z when a reload removes z: every zone waits for A (a
    reload never forgets a lost person); C walking into view 6 m away cannot be A, and
    releases nothing; A seen again releases every zone."""
    zones = [_zone("z", "run", 3.0, latch=False), _zone("w", "run", -6.0, latch=False)]
    chain = SafetyChain(_cfg(zones))

    def reload() -> None:
        assert chain.reconfigure(_cfg(zones[1:]), restart_fusion=False) is None

    _stranger_while_hidden(chain, "reload removed", 0.5, reload)


def test_hostile_people_form_lines_never_clear_a_zone_with_someone_inside():
    """Person 1 stands in the zone (STOP). Then, from camera a: lines stamped an hour
    ahead that place everybody far away (refused, counted); a line listing 17 people and
    one listing nobody's joints as strings (parse errors naming the field); the same
    frame repeated (no gain: the zone stays); a reload that restarts fusion and a zone-set
    switch mid-intrusion (refused: the zone has latched; the reload keeps the latch). No
    verdict is CLEAR, and the loop goes on (the chain keeps taking b's frames)."""
    zones = [_zone("z", "run", 3.0, latch=True), _zone("w", "idle", -4.0, latch=False)]
    cfg = _cfg(zones)
    chain = SafetyChain(cfg)
    person = Person()
    runs = _run(chain, lambda t: _both(person.at(3.0), person.at(0.0)), 0.0, 3.0)
    assert runs[-1][1].report.state is S.STOP
    t = 3.0
    far = person.at(-8.0)
    states = []
    for k in range(30):
        now = t + k / 30
        assert chain.observe(_line(now + 3600.0, "a", [far, far]), now) is None  # future
        frame = _line(now, "b", [person.at(3.0), person.at(0.0)])
        chain.observe(frame, now)
        chain.observe(frame, now)  # the same frame again
        states.append(chain.verdict(now, now).report.state)
    assert chain.refused[("camera a", "future")] == 30
    assert S.CLEAR not in states
    crowd = json.dumps({"t": now, "camera": "a", "people": [{"joints": {}}] * 17})
    with pytest.raises(InputError, match="field 'people': expected a list of at most 16"):
        parse_observation(crowd, "zenoh", 7)
    bad = json.dumps({"t": now, "camera": "a", "people": [{"joints": {"pelvis": "x"}}]})
    with pytest.raises(InputError, match=r"people\[0\]\.joints\.pelvis"):
        parse_observation(bad, "zenoh", 8)
    # a reload (fusion restarted) and a switch to the other set while person 1 is inside
    assert chain.reconfigure(cfg, restart_fusion=True) is None
    out = chain.zone_set_message("idle")
    assert (out.accepted, out.reason) == (False, "latched")
    runs = _run(chain, lambda t: _both(person.at(3.0), person.at(0.0)), 4.0, 5.0)
    assert S.CLEAR not in {v.report.state for _, v in runs}
    assert runs[-1][1].report.state is S.STOP
    assert runs[-1][1].report.latched == ("z",)


def _tracked_line(t: float, camera: str, people: list[tuple[np.ndarray, float, int]]):
    """A people-form line whose people carry one confidence for every joint and the
    camera's tracker id."""
    body = {
        "t": t,
        "camera": camera,
        "people": [
            {
                "joints": {j.key: (None if np.isnan(p[j]).any() else p[j].tolist()) for j in Joint},
                "confidence": {j.key: conf for j in Joint if not np.isnan(p[j]).any()},
                "track": track,
            }
            for p, conf, track in people
        ],
    }
    return parse_observation(json.dumps(body), "test", 1)


def _run_tracked(chain: SafetyChain, scene, t0: float, t1: float) -> list[Verdict]:
    out = []
    for t in np.arange(t0, t1, 1 / 30):
        for camera, people in scene(float(t)).items():
            chain.observe(_tracked_line(float(t), camera, people), float(t))
            out.append(chain.verdict(float(t), float(t)))
    return out


def _arm(x: float) -> np.ndarray:
    arm = np.full((len(Joint), 3), np.nan)
    arm[Joint.LEFT_ELBOW] = (x - 0.3, 0.0, 1.2)
    arm[Joint.LEFT_WRIST] = (x, 0.0, 1.2)
    return arm


def test_a_person_seen_without_any_torso_joint_is_never_dropped():
    """A second person of camera a shows only an arm (no torso joint: their body behind
    the robot, the arm through a gap) whose hand is in the zone: no track can follow
    them, yet the zone STOPs from the first frame (the arm hung from its elbow as a large
    adult's body); a person of whom camera a is sure of nothing (every joint doubtful)
    under a tracker id no track has makes the cell UNKNOWN, named; under the id of the
    person camera a follows, it is that person, hidden (CLEAR)."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    _run(chain, lambda t: _both(person.at(0.0)), 0.0, 3.0)
    runs = _run(chain, lambda t: {"a": [person.at(0.0), _arm(2.7)], "b": [person.at(0.0)]}, 3, 3.5)
    assert {v.report.state for _, v in runs} == {S.STOP}

    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    here = lambda t: {"a": [(person.at(0.0), 0.9, 7)], "b": [(person.at(0.0), 0.9, 7)]}  # noqa: E731
    assert _run_tracked(chain, here, 0.0, 3.0)[-1].report.state is S.CLEAR
    doubtful = person.at(1.5)
    stranger = lambda t: {"a": [*here(t)["a"], (doubtful, 0.3, 8)], "b": here(t)["b"]}  # noqa: E731
    runs_v = _run_tracked(chain, stranger, 3.0, 3.3)
    assert {v.report.state for v in runs_v} == {S.UNKNOWN}
    assert "camera a sees a person whom no track follows" in runs_v[-1].report.reason
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    _run_tracked(chain, here, 0.0, 3.0)
    hidden = lambda t: {"a": [(doubtful, 0.3, 7)], "b": here(t)["b"]}  # noqa: E731
    assert {v.report.state for v in _run_tracked(chain, hidden, 3.0, 3.5)} == {S.CLEAR}


def test_a_person_hidden_inside_during_a_doubt_is_missed_after_it():
    """Person A stands inside the zone, B outside; a third view that the cameras are sure
    of nothing of (every zone UNKNOWN: someone in view whom nobody can place) comes for
    0.3 s, and A is hidden from its middle on; when it goes, only B is placed: the zone
    waits for A (before, it read CLEAR once held, with A inside)."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    a, b = (lambda: (person.at(3.0), 0.9, 1)), (lambda: (person.at(0.0), 0.9, 2))
    doubt = lambda: (person.at(-2.0), 0.1, 9)  # noqa: E731
    _run_tracked(chain, lambda t: {c: [a(), b()] for c in ("a", "b")}, 0.0, 3.0)
    _run_tracked(chain, lambda t: {c: [a(), b(), doubt()] for c in ("a", "b")}, 3.0, 3.3)
    _run_tracked(chain, lambda t: {c: [b(), doubt()] for c in ("a", "b")}, 3.3, 3.6)
    after = _run_tracked(chain, lambda t: {c: [b()] for c in ("a", "b")}, 3.6, 6.0)
    assert {v.report.state for v in after} == {S.UNKNOWN}
    assert "lost from view in or near z" in after[-1].report.reason


def test_a_strays_arm_hangs_from_the_person_its_tracker_id_names():
    """Camera a follows the person (tracker id 7); then it sees only their arm, reaching
    2.5 m out towards the zone (the body hidden), under the same id: judged as that
    person with the arm where camera a sees it, a capsule from their shoulder out to it,
    so the zone the hand is in STOPs, while a zone beside the shoulder-to-hand line but
    beyond a large adult's body from the elbow stays CLEAR (hung alone from the elbow
    it would not)."""
    zones = [_zone("z", "run", 3.0, latch=False), _zone("beside", "run", 1.2, latch=False)]
    zones[1]["min"], zones[1]["max"] = [0.8, 1.6, 0.0], [1.6, 2.4, 2.0]
    chain = SafetyChain(_cfg(zones))
    person = Person()
    here = lambda t: {"a": [(person.at(0.0), 0.9, 7)], "b": [(person.at(0.0), 0.9, 7)]}  # noqa: E731
    assert _run_tracked(chain, here, 0.0, 3.0)[-1].report.state is S.CLEAR
    arm = _arm(2.7)
    reach = lambda t: {"a": [(arm, 0.9, 7)], "b": here(t)["b"]}  # noqa: E731
    report = _run_tracked(chain, reach, 3.0, 3.3)[-1].report
    states = {n: s for n, s, _ in report.zones}
    assert states["z"] is S.STOP
    assert states["beside"] is S.CLEAR


def test_hostile_lines_with_strays_never_clear_the_zone_an_arm_is_in():
    """A followed person (tracker id 7) stands far off while camera a also sees an arm
    with no torso (id 9) whose hand is in the latching zone: STOP, latched. Then from
    camera a: lines an hour ahead without the arm (refused), the arm under the followed
    person's id (a spoofed id: judged on that person, the hand still in), the same frame
    twice, sixteen strays in one line (more than max_people: UNKNOWN), a reload that
    restarts fusion and a zone-set switch (refused: latched). No verdict is CLEAR and
    every verdict comes (the loop goes on)."""
    zones = [_zone("z", "run", 3.0, latch=True), _zone("w", "idle", -4.0, latch=False)]
    cfg = _cfg(zones)
    chain = SafetyChain(cfg)
    person = Person()
    here = lambda t: {"a": [(person.at(0.0), 0.9, 7)], "b": [(person.at(0.0), 0.9, 7)]}  # noqa: E731
    _run_tracked(chain, here, 0.0, 3.0)
    arm = _arm(2.7)
    reach = lambda t: {"a": [(person.at(0.0), 0.9, 7), (arm, 0.9, 9)], "b": here(t)["b"]}  # noqa: E731
    assert _run_tracked(chain, reach, 3.0, 3.2)[-1].report.latched == ("z",)
    states = []
    for k in range(15):
        now = 3.2 + k / 30
        future = _tracked_line(now + 3600.0, "a", [(person.at(0.0), 0.9, 7)])
        assert chain.observe(future, now) is None
        spoofed = _tracked_line(now, "a", [(arm, 0.9, 7)])
        chain.observe(spoofed, now)
        chain.observe(spoofed, now)  # the same frame again
        chain.observe(_tracked_line(now, "b", [(person.at(0.0), 0.9, 7)]), now)
        states.append(chain.verdict(now, now).report.state)
    assert chain.refused[("camera a", "future")] == 15
    assert set(states) == {S.STOP}
    now += 1 / 30
    many = _tracked_line(now, "a", [(_arm(2.7 + 0.01 * i), 0.9, 20 + i) for i in range(16)])
    chain.observe(many, now)
    report = chain.verdict(now, now).report
    assert report.state is S.UNKNOWN
    assert "max_people" in report.reason
    assert chain.reconfigure(cfg, restart_fusion=True) is None
    out = chain.zone_set_message("idle")
    assert (out.accepted, out.reason) == (False, "latched")
    after = _run_tracked(chain, reach, now + 0.1, now + 1.0)
    assert len(after) == 54
    assert S.CLEAR not in {v.report.state for v in after}
    assert after[-1].report.state is S.STOP


def test_a_walking_persons_track_keeps_their_speed_when_cameras_outnumber_the_ticks():
    """Four cameras, each 30 Hz and staggered, and a person walking at 1 m/s: their fuser
    ticks on one frame in four. Each push that did not tick handed the unchanged fused
    torso back as new, at a later time: a step of zero that halved the track's velocity
    (median 0.4-0.7 m/s measured for 1 m/s walkers in the people benchmark)."""
    from skelfuse.fusion.crowd import CrowdFuser
    from skelfuse.fusion.fuser import CameraModel
    from skelfuse.fusion.params import preset

    crowd = CrowdFuser([CameraModel(c, np.eye(4)) for c in "abcd"], preset("improved"))
    person = Person()
    speeds = []
    for t in np.arange(0.0, 4.0, 1 / 30):
        for k, camera in enumerate("abcd"):
            s = float(t) + k / 120  # staggered captures
            crowd.push(_line(s, camera, [person.at(1.0 * s)]))
        (track,) = crowd.tracker.active()
        if t >= 2.0:
            speeds.append(float(np.linalg.norm(track.velocity)))
    assert abs(float(np.median(speeds)) - 1.0) < 0.1, np.median(speeds)


def test_views_split_into_hips_and_shoulders_never_clear_a_zone_with_someone_inside():
    """The torso fallback as a hostile peer may use it: person 1 stands in the zone, then
    camera a lists only their shoulders and camera b only their hips (no torso joint in
    common: matched on the floor plan, ambiguous), a hips-only "person" 0.15 m off on the
    floor (that could merge with them), the same frames repeated, lines an hour ahead
    placing everybody far away (refused), a reload that restarts fusion and a switch to
    the other zone set mid-intrusion (the switched-in set starts held). No verdict is
    CLEAR while they are inside, and every verdict comes. When they walk out, seen whole,
    the zone still waits for the second "person" the peer placed in it (lost inside: never
    CLEAR on a count the data cannot make), until an operator's reset."""
    zones = [_zone("z", "run", 3.0, latch=False), _zone("w", "idle", 3.0, latch=False)]
    cfg = _cfg(zones)
    chain = SafetyChain(cfg)
    person = Person()
    runs = _run(chain, lambda t: _both(person.at(3.0)), 0.0, 3.0)
    assert runs[-1][1].report.state is S.STOP
    shoulders = [Joint.SHOULDER_MID, Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]
    hips = [Joint.PELVIS, Joint.LEFT_HIP, Joint.RIGHT_HIP]

    def only(joints: np.ndarray, keep: list[Joint]) -> np.ndarray:
        out = np.full_like(joints, np.nan)
        out[keep] = joints[keep]
        return out

    far = person.at(-8.0)
    states, ambiguous = [], set()
    for k in range(60):
        now = 3.0 + k / 30
        beside = person.at(3.15)
        lines = [
            _line(now, "a", [only(person.at(3.0), shoulders), only(beside, hips)]),
            _line(now, "b", [only(person.at(3.0), hips)]),
        ]
        for line in lines + lines:  # each frame twice
            chain.observe(line, now)
        assert chain.observe(_line(now + 3600.0, "a", [far]), now) is None  # future
        if k == 20:
            assert chain.reconfigure(cfg, restart_fusion=True) is None
        if k == 40:
            out = chain.zone_set_message("idle")
            assert out.accepted, out.reason
        verdict = chain.verdict(now, now)
        states.append(verdict.report.state)
        ambiguous |= {p.id for p in chain.persons(now) if p.ambiguous}
    assert len(states) == 60
    assert S.CLEAR not in states
    assert S.WARN not in states
    assert ambiguous  # the split views were matched and flagged
    assert chain.refused[("camera a", "future")] == 60
    runs = _run(chain, lambda t: _both(person.at(0.0)), 5.0, 8.0)
    assert S.CLEAR not in {v.report.state for _, v in runs}
    assert "lost from view in or near w" in runs[-1][1].report.reason
    assert chain.judge.reset("w") is None  # what a verified reset does
    runs = _run(chain, lambda t: _both(person.at(0.0)), 8.0, 9.0)
    assert runs[-1][1].report.state is S.CLEAR


def _line_with_confidence(t: float, camera: str, people: list[tuple[np.ndarray, np.ndarray]]):
    """A people-form line whose people carry a confidence per joint."""
    body = {
        "t": t,
        "camera": camera,
        "people": [
            {
                "joints": {j.key: p[j].tolist() for j in Joint if not np.isnan(p[j]).any()},
                "confidence": {j.key: float(c[j]) for j in Joint if not np.isnan(p[j]).any()},
            }
            for p, c in people
        ],
    }
    return parse_observation(json.dumps(body), "test", 1)


def test_a_hip_read_far_off_places_no_pelvis_for_who_is_who():
    """Camera b alone sees the person, sure of their left hip and arms, its right hip read
    3 m off at the background's depth (doubtful): the pelvis derived from the two hips is
    1.5 m off, and its averaged confidence (0.6) would count it sure. Association and the
    views the judge places a person by (when not fused) go by what the camera is sure of,
    so they must not take that pelvis: the person stays one track, and camera b's view of
    them has no pelvis (with the pelvis taken, a view no longer fitting its track starts
    a second one, a person who never was, whom the zones then wait for when it goes: found
    with four cameras)."""
    chain = SafetyChain(_cfg([_zone("z", "run", 3.0, latch=False)]))
    person = Person()
    sure = np.full(len(Joint), 0.9)

    def misread(t: float) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
        joints, conf = person.at(0.0), sure.copy()
        for j in (Joint.PELVIS, Joint.SPINE, Joint.SHOULDER_MID):
            joints[j] = np.nan  # derived, as trackers give no such keypoints
        joints[Joint.RIGHT_HIP, 0] += 3.0
        conf[[Joint.RIGHT_HIP, Joint.LEFT_SHOULDER, Joint.RIGHT_SHOULDER]] = 0.3
        return {"a": [], "b": [(joints, conf)]}

    for scene, t0, t1 in (
        (lambda t: {c: [(person.at(0.0), sure)] for c in ("a", "b")}, 0.0, 2.0),
        (misread, 2.0, 3.0),
    ):
        for t in np.arange(t0, t1, 1 / 30):
            for camera, people in scene(float(t)).items():
                chain.observe(_line_with_confidence(float(t), camera, people), float(t))
                chain.verdict(float(t), float(t))
            assert [p.id for p in chain.persons(float(t))] == [1]
    (only,) = chain.persons(3.0)
    assert only.state == "confirmed"
    assert "b" in only.views
    assert np.isnan(only.views["b"][Joint.PELVIS]).all()


def test_a_single_form_view_places_nobody_by_a_pelvis_from_a_misread_hip():
    """The single form's views, what the judge places a person not fused yet by, follow
    the same rule as the people form's: camera b sure of the left hip, its right hip read
    3 m off (doubtful), gives no pelvis; sure of both hips, it gives the one between them."""
    from skelfuse.fusion.fuser import CameraModel, Fuser
    from skelfuse.fusion.params import IMPROVED
    from skelfuse.observation import Observation

    fuser = Fuser([CameraModel("b", np.eye(4))], IMPROVED)
    person = Person()
    for t, doubtful in ((0.0, 0.3), (0.1, 0.9)):
        joints = person.at(0.0)
        joints[[Joint.PELVIS, Joint.SPINE, Joint.SHOULDER_MID]] = np.nan  # derived
        joints[Joint.RIGHT_HIP, 0] += 3.0
        conf = np.full(len(Joint), 0.9)
        conf[[Joint.PELVIS, Joint.SPINE, Joint.SHOULDER_MID]] = np.nan
        conf[Joint.RIGHT_HIP] = doubtful
        fuser.push(Observation(t, "b", joints, confidence=conf))
        pelvis = fuser.camera_views(t, sure=True)["b"][Joint.PELVIS]
        assert np.isnan(pelvis).all() == (doubtful < IMPROVED.min_confidence)


def test_a_hip_read_on_an_occluder_by_a_third_camera_leaves_no_zone_waiting():
    """A person outside the zone, followed by cameras a and b; camera c, which never gave
    them a tracker id, lists for 0.3 s one hip of them read on something in front of it,
    a point inside the zone on c's ray through their hip: STOP while it lasts (judged
    where it puts them), and once it goes the zone is CLEAR after its hold (before, the
    reading started a third person, and its loss left the zone waiting for good)."""
    from skelfuse.config import parse_config

    c_at = np.array([1.0, 0.0, 1.0])
    to_c = np.eye(4)
    to_c[:3, 3] = c_at
    eye = np.eye(4).tolist()
    cfg = parse_config(
        {
            "cameras": [
                {"name": "a", "to_world": eye},
                {"name": "b", "to_world": eye},
                {"name": "c", "to_world": to_c.tolist()},
            ],
            "zones": [_zone("z", "run", 3.0, latch=False)],
            "safety": {"hold_ms": 300, "zone_set_switch": "unsigned"},
        },
        "test",
    )
    chain = SafetyChain(cfg)
    person = Person()
    hip = person.at(5.0)[Joint.LEFT_HIP]
    on_occluder = np.full((len(Joint), 3), np.nan)
    on_occluder[Joint.LEFT_HIP] = c_at + 0.5 * (hip - c_at) - c_at  # c's frame: the ray's middle
    assert 2.5 < (on_occluder[Joint.LEFT_HIP] + c_at)[0] < 3.5  # inside the zone

    def scene(reading: bool):
        return lambda t: {
            "a": [(person.at(5.0), 0.9, 7)],
            "b": [(person.at(5.0), 0.9, 7)],
            "c": [(on_occluder, 0.9, 9)] if reading else [],
        }

    assert _run_tracked(chain, scene(False), 0.0, 3.0)[-1].report.state is S.CLEAR
    during = _run_tracked(chain, scene(True), 3.0, 3.3)
    assert during[-1].report.state is S.STOP
    after = _run_tracked(chain, scene(False), 3.3, 5.0)
    assert after[-1].report.state is S.CLEAR, after[-1].report.reason
    assert [p.id for p in chain.persons(5.0)] == [1]  # one person, never a second track

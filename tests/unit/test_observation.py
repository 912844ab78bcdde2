import io
import json

import numpy as np
import pytest

from skelfuse.errors import InputError
from skelfuse.observation import (
    Observation,
    observation_to_json,
    parse_observation,
    read_observations,
)
from skelfuse.skeleton import N_JOINTS, Joint


def line(**kw):
    obj = {
        "t": 1.5,
        "camera": "left",
        "joints": {"left_wrist": [0.1, 0.2, 1.3], "left_elbow": None},
    }
    obj.update(kw)
    return json.dumps(obj)


def test_round_trip():
    j = np.full((N_JOINTS, 3), np.nan)
    j[Joint.RIGHT_HIP] = [0.1, -0.2, 2.0]
    conf = np.full(N_JOINTS, np.nan)
    conf[Joint.RIGHT_HIP] = 0.9
    o = Observation(12.25, "right", j, 0.04, conf)
    back = parse_observation(observation_to_json(o), "x", 1, ["right"])
    np.testing.assert_array_equal(back.joints, j)
    assert back.depth_step == 0.04
    assert back.confidence[Joint.RIGHT_HIP] == 0.9


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("{not json", "not JSON"),
        (line(t="soon"), "field 't'"),
        (line(t=float("nan")), "field 't'"),
        (line(camera="middle"), "field 'camera'"),
        (line(joints={"left_wrist": [0, 1]}), "joints.left_wrist"),
        (line(joints={"left_wrist": [0, 1, float("inf")]}), "joints.left_wrist"),
        (line(joints={"nose": [0, 1, 2]}), "joints.nose"),
        (line(depth_step=-1), "depth_step"),
        (line(confidence={"left_wrist": 2}), "confidence.left_wrist"),
        ("[1, 2]", "expected a JSON object"),
    ],
)
def test_bad_lines_name_the_file_line_and_field(text, field):
    with pytest.raises(InputError) as e:
        parse_observation(text, "rec.jsonl", 7, ["left", "right"])
    assert "rec.jsonl:7" in str(e.value)
    assert field in str(e.value)


def test_time_going_backwards_is_refused_with_its_line():
    text = line(t=2.0) + "\n" + line(camera="right", t=1.0) + "\n" + line(t=1.9) + "\n"
    it = read_observations(io.StringIO(text), "rec.jsonl", ["left", "right"])
    assert next(it).t == 2.0
    assert next(it).camera == "right"
    with pytest.raises(InputError, match=r"rec.jsonl:3: field 't': camera 'left' went back"):
        next(it)


def test_extra_fields_are_ignored_and_empty_lines_are_errors():
    obs = list(read_observations(io.StringIO(line(extra=1) + "\n"), "r", ["left"]))
    assert obs[0].t == 1.5
    with pytest.raises(InputError, match="r:2: empty line"):
        list(read_observations(io.StringIO(line() + "\n\n"), "r", ["left"]))


def test_depth_valid_and_persons_round_trip_and_are_checked():
    import re

    import numpy as np
    import pytest

    from skelfuse.errors import InputError
    from skelfuse.observation import Observation, observation_to_json, parse_observation

    obs = Observation(1.0, "a", np.full((11, 3), 0.5), None, None, 0.75, 2)
    back = parse_observation(observation_to_json(obs), "mem", 1)
    assert (back.depth_valid, back.persons) == (0.75, 2)
    for field, value, expected in [
        ("depth_valid", 1.5, "a share in [0, 1]"),
        ("persons", -1, "a count of people >= 0"),
        ("persons", 1.5, "a count of people >= 0"),
    ]:
        text = observation_to_json(obs).replace(
            f'"{field}":{getattr(obs, field)}', f'"{field}":{value}'
        )
        with pytest.raises(InputError, match=re.escape(f"field '{field}': expected {expected}")):
            parse_observation(text, "mem", 1)


def _people_line(people, **kw):
    obj = {"t": 2.0, "camera": "left", "people": people}
    obj.update(kw)
    return json.dumps(obj)


def test_the_people_form_lists_every_person_the_first_as_the_single_form():
    a = {"joints": {"pelvis": [0.0, 0.1, 2.0]}, "track": 4, "confidence": {"pelvis": 0.9}}
    b = {"joints": {"pelvis": [0.5, 0.1, 2.5], "left_wrist": None}, "depth_step": 0.02}
    obs = parse_observation(_people_line([a, b], depth_valid=0.8), "rec", 1)
    assert obs.persons == 2  # more than one in a camera: the chain's "crowded" rule
    assert obs.people is not None
    assert [p.track for p in obs.people] == [4, None]
    np.testing.assert_array_equal(obs.joints[Joint.PELVIS], [0.0, 0.1, 2.0])
    assert obs.confidence is not None
    assert obs.confidence[Joint.PELVIS] == 0.9
    assert obs.people[1].depth_step == 0.02
    assert np.isnan(obs.people[1].joints[Joint.LEFT_WRIST]).all()
    back = parse_observation(observation_to_json(obs), "rec", 1)  # written in the same form
    assert back.people is not None
    assert [p.track for p in back.people] == [4, None]
    np.testing.assert_array_equal(back.people[1].joints, obs.people[1].joints)
    assert back.depth_valid == 0.8
    nobody = parse_observation(_people_line([]), "rec", 2)
    assert nobody.persons == 0
    assert np.isnan(nobody.joints).all()


@pytest.mark.parametrize(
    ("people", "extra", "field"),
    [
        ([], {"joints": {}}, "joints"),  # both forms in one line
        ([], {"persons": 1}, "persons"),
        ({"joints": {}}, {}, "people"),
        ([{"joints": {}}] * 17, {}, "people"),
        (["x"], {}, "people[0]"),
        ([{"joints": {}}, {"joints": {"knee": [0, 0, 1]}}], {}, "people[1].joints.knee"),
        ([{"joints": {"pelvis": [0, 0, float("nan")]}}], {}, "people[0].joints.pelvis"),
        ([{"joints": {}, "track": -1}], {}, "people[0].track"),
        ([{"joints": {}, "track": True}], {}, "people[0].track"),
        ([{"joints": {}, "id": 3}], {}, "people[0].id"),
        ([{"track": 3}], {}, "people[0].joints"),
    ],
)
def test_bad_people_name_the_line_and_the_person(people, extra, field):
    with pytest.raises(InputError) as e:
        parse_observation(_people_line(people, **extra), "rec.jsonl", 7)
    assert "rec.jsonl" in str(e.value)
    assert "7" in str(e.value)
    assert f"'{field}'" in str(e.value)

"""Every parser of an input from outside, under Hypothesis: observation lines (files and
Zenoh), robot states, resets, zone-set switches, clock-reply JSON, the cell config, and
telegram bytes in plc-monitor's checker. Only the documented errors, never a traceback,
never a hang (each example has a deadline)."""

from __future__ import annotations

import json
import string
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skelfuse.config import loads_config, parse_config
from skelfuse.errors import ConfigError, InputError
from skelfuse.jsonin import MAX_DEPTH, QUOTE_CHARS, PayloadError, load_json
from skelfuse.observation import parse_observation
from skelfuse.outputs.telegram import LENGTH, Telegram, TelegramChecker
from skelfuse.safety.chain import SafetyChain
from skelfuse.safety.commands import CommandVerifier
from skelfuse.safety.robot import parse_robot_state
from skelfuse.safety.settings import Bounds
from skelfuse.safety.states import SafetyState, StatusBit
from skelfuse.skeleton import Joint

EYE = np.eye(4).tolist()
SETTINGS = settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([10**400, -(10**400), 1e308, 0, -0.0, True, False]),
)
scalars = st.one_of(st.none(), numbers, st.text(max_size=20))
json_values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=10), inner, max_size=5)
    ),
    max_leaves=30,
)
joint_names = st.sampled_from([j.key for j in Joint] + ["nose", "", "x" * 500])
joint_values = st.one_of(st.none(), st.lists(numbers, min_size=0, max_size=4), json_values)
observation_like = st.fixed_dictionaries(
    {},
    optional={
        "t": st.one_of(numbers, st.text(max_size=5)),
        "camera": st.one_of(st.sampled_from(["left", "right", "x" * 300]), json_values),
        "joints": st.one_of(st.dictionaries(joint_names, joint_values, max_size=6), json_values),
        "confidence": st.one_of(st.dictionaries(joint_names, numbers, max_size=3), json_values),
        "depth_step": numbers,
        "depth_valid": numbers,
        "persons": st.one_of(numbers, json_values),
        "people": st.one_of(
            st.lists(
                st.fixed_dictionaries(
                    {},
                    optional={
                        "joints": st.dictionaries(joint_names, joint_values, max_size=4),
                        "track": st.one_of(numbers, json_values),
                        "depth_step": numbers,
                        "x": json_values,
                    },
                ),
                max_size=20,
            ),
            json_values,
        ),
    },
)


def _outcome(fn: Any, *args: Any, error: type[Exception]) -> tuple[Any, Exception | None]:
    """(result, None), or (None, the error) when ``fn`` raised ``error`` (and only that)."""
    try:
        return fn(*args), None
    except error as e:
        return None, e


def _dump(value: Any) -> str:
    try:
        return json.dumps(value)
    except (ValueError, OverflowError):
        return "null"


def _text_payloads(structured: st.SearchStrategy[Any]) -> st.SearchStrategy[str | bytes]:
    deep = st.integers(min_value=1, max_value=50_000).map(lambda n: "[" * n + "]" * n)
    long_number = st.integers(min_value=1, max_value=20_000).map(lambda n: '{"t": ' + "9" * n + "}")
    return st.one_of(
        structured.map(_dump),
        json_values.map(_dump),
        st.text(max_size=200),
        st.binary(max_size=200),
        deep,
        long_number,
    )


@SETTINGS
@given(_text_payloads(observation_like))
def test_observation_lines_raise_only_input_errors(payload: str | bytes):
    obs, e = _outcome(
        parse_observation, payload, "rec.jsonl", 3, ["left", "right"], error=InputError
    )
    if e is not None:
        assert str(e).startswith("rec.jsonl:3: ")
        assert len(str(e)) < 3 * QUOTE_CHARS + 300  # the payload is never quoted whole
        return
    assert obs.camera in ("left", "right")
    assert np.isfinite(obs.t)
    finite = obs.joints[np.isfinite(obs.joints).all(axis=1)]
    assert np.isfinite(finite).all()


robot_like = st.fixed_dictionaries(
    {},
    optional={
        "t": numbers,
        "points": st.one_of(st.lists(st.lists(numbers, max_size=4), max_size=70), json_values),
        "radii": st.one_of(st.lists(numbers, max_size=8), json_values),
        "speed": numbers,
    },
)


@SETTINGS
@given(_text_payloads(robot_like))
def test_robot_states_raise_only_payload_errors_and_are_bounded(payload: str | bytes):
    bounds = Bounds()
    state, e = _outcome(parse_robot_state, payload, "robot state", bounds, error=PayloadError)
    if e is not None:
        assert str(e).startswith("robot state: ")
        return
    assert not bounds.outside(state.points).any()
    assert np.isfinite(state.points).all()
    assert (state.radii <= 2.0).all()
    assert state.speed_m_s is None or 0 <= state.speed_m_s <= 10.0


reset_like = st.fixed_dictionaries(
    {},
    optional={"zone": json_values, "t": numbers, "mac": st.one_of(st.text(max_size=70), numbers)},
)


@SETTINGS
@given(_text_payloads(reset_like))
def test_resets_are_refused_with_a_reason_never_raised(payload: str | bytes):
    for kind in ("reset", "zone-set"):
        checked = CommandVerifier(b"0123456789abcdef-cell", "c").check(kind, payload, 1.8e9)
        assert isinstance(checked.name, str)
        assert checked.reason != "ok"  # none of these carries a good mac


def _chain() -> SafetyChain:
    cfg = parse_config(
        {
            "cameras": [{"name": "left", "to_world": EYE}],
            "zones": [
                {
                    "name": "z",
                    "set": "a",
                    "level": "protective",
                    "shape": "cylinder",
                    "center": [0, 0],
                    "radius": 0.5,
                    "z_min": 0,
                    "z_max": 2,
                }
            ],
            "robot": {"source": "zenoh"},
            "safety": {"zone_set_switch": "unsigned"},
        },
        "test",
    )
    return SafetyChain(cfg)


@SETTINGS
@given(_text_payloads(st.text(max_size=300)), _text_payloads(robot_like))
def test_the_chain_refuses_bad_control_messages_without_changing_its_verdict(
    zone_set: str | bytes, robot: str | bytes
):
    chain = _chain()
    before = chain.verdict(10.0, 10.0).report
    outcome = chain.zone_set_message(zone_set, 10.0)
    if outcome.accepted:
        assert outcome.name == "a"
    chain.robot_message(robot, 10.0)
    after = chain.verdict(10.0, 10.0).report
    assert after.state is before.state is SafetyState.UNKNOWN  # no camera: never CLEAR
    assert after.zone_set == "a"


@SETTINGS
@given(_text_payloads(st.just(None)))
def test_untrusted_json_raises_only_payload_errors(payload: str | bytes):
    _, e = _outcome(load_json, payload, "x", error=PayloadError)
    if e is not None:
        assert str(e).startswith("x: ")
        assert len(str(e)) < QUOTE_CHARS + 200


def test_the_three_json_traps_are_payload_errors():
    for text in ("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1), '{"a": ' + "9" * 5000 + "}"):
        value, e = _outcome(load_json, text, "x", error=PayloadError)
        if e is not None:
            continue
        assert value == {"a": float("inf")}  # a huge integer reads as inf: fails every check
    big = load_json('{"t": ' + "1" + "0" * 400 + "}", "x")
    assert big["t"] == float("inf")


def test_nesting_counts_brackets_outside_strings_only():
    """Deep nesting is refused however many brackets come before it; brackets inside
    strings (escaped quotes and all) never count."""
    deep = "[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1)
    for text in (deep, '["[[[[", ' + deep + "]", '{"a": "\\"", "b": ' + deep + "}"):
        with pytest.raises(PayloadError, match="nested deeper"):
            load_json(text, "x")
    for text in (
        json.dumps({"name": "[{" * 100}),
        json.dumps(['"[[[[' * 20, [[1]]]),
        "[" * MAX_DEPTH + "]" * MAX_DEPTH,
    ):
        assert load_json(text, "x") == json.loads(text)


toml_keys = st.sampled_from(
    ["cell", "cameras", "fusion", "zones", "safety", "robot", "serial", "daemon", "zenoh", "x"]
)
config_like = st.dictionaries(toml_keys, json_values, max_size=5)


@SETTINGS
@given(
    config_like,
    st.lists(
        st.dictionaries(
            st.sampled_from(["name", "to_world", "source", "shape", "min", "max", "bounds"]),
            json_values,
            max_size=4,
        ),
        max_size=3,
    ),
)
def test_config_documents_raise_only_config_errors(doc: dict[str, Any], tables: list[Any]):
    doc = dict(doc)
    if tables:
        doc["cameras"] = [{"name": "a", "to_world": EYE, **t} for t in tables]
        doc["cell"] = {"name": "c", "bounds": tables[0].get("bounds")}
    _, e = _outcome(parse_config, doc, "cell.toml", error=ConfigError)
    if isinstance(e, ConfigError):
        assert e.problems
        assert all(isinstance(p, str) and p for p in e.problems)


toml_lines = st.lists(
    st.one_of(
        st.sampled_from(
            [
                "[cell]",
                "[[cameras]]",
                "[fusion]",
                "[[zones]]",
                "[safety]",
                "[robot]",
                "[daemon]",
                "[zenoh]",
                'name = "a"',
                "to_world = [[1,0,0,0]]",
                "mode = 'paper'",
                "bounds = {min = [0,0,0], max = [1,1,1]}",
                "hold_ms = -1",
                "x = 1e999",
                "y = " + "9" * 5000,
                "z = [[[[[[[[[[[]]]]]]]]]]]",
                "= broken",
            ]
        ),
        st.text(max_size=40),
    ),
    max_size=12,
)


@SETTINGS
@given(toml_lines)
def test_config_text_raises_only_config_errors(lines: list[str]):
    _, e = _outcome(loads_config, "\n".join(lines), "cell.toml", error=ConfigError)
    if isinstance(e, ConfigError):
        assert e.problems
        assert str(e).startswith("cell.toml: ")


good = Telegram(1, 0, 0, 20, SafetyState.CLEAR, StatusBit.CALIBRATED, 0xFFFC).pack()


@SETTINGS
@given(
    st.lists(
        st.one_of(
            st.binary(max_size=80), st.just(good), st.binary(min_size=LENGTH, max_size=LENGTH)
        ),
        max_size=8,
    )
)
def test_plc_monitor_checks_any_bytes_without_raising(chunks: list[bytes]):
    checker = TelegramChecker(connection_id=1)
    t = 0.0
    for chunk in chunks:
        t += 0.01
        for telegram in checker.feed(chunk, t):
            assert telegram.connection_id == 1
            assert Telegram.unpack(telegram.pack(), 1) == telegram


def test_field_names_in_errors_use_only_printable_text():
    bad = json.dumps({"t": 1.0, "camera": "left", "joints": {"\u0000" * 300: [0, 0, 1]}})
    with pytest.raises(InputError) as info:
        parse_observation(bad, "rec", 1, ["left"])
    assert len(str(info.value)) < 3 * QUOTE_CHARS + 300
    assert all(ch in string.printable for ch in str(info.value))

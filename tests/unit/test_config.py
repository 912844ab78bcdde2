from pathlib import Path

import numpy as np
import pytest

from skelfuse.config import load_config, parse_config
from skelfuse.errors import ConfigError
from skelfuse.sim.cell import default_cameras

ROOT = Path(__file__).resolve().parents[2]
EYE = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def test_builtin_cell_matches_the_simulator():
    cfg = load_config(ROOT / "config" / "skelfuse.toml")
    sim = default_cameras(2)
    assert [c.name for c in cfg.cameras] == [c.name for c in sim]
    for c, s in zip(cfg.cameras, sim, strict=True):
        np.testing.assert_allclose(c.to_world, s.to_world, atol=1e-8)
    assert cfg.fusion.mode == "improved"


def test_minimal_offline_config_is_valid():
    cfg = parse_config({"cameras": [{"name": "a", "to_world": EYE}]}, "mem")
    assert cfg.cameras[0].source == "sim"
    assert cfg.fusion.staleness_s == 0.1


def test_every_problem_is_reported_at_once_with_dotted_keys():
    data = {
        "cell": {"nmae": "x"},
        "cameras": [
            {"name": "a", "to_world": [[1, 0], [0, 1]]},
            {"name": "a", "to_world": EYE, "sorce": "oak"},
            {"to_world": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        ],
        "fusion": {
            "mode": "fast",
            "staleness_s": "long",
            "lengths": {"window": 1},
            "max_people": 17,
            "confirm_frames": 2.5,
        },
        "serial": {"telegram_version": 1.0},
        "sim": {"people": 5},
    }
    with pytest.raises(ConfigError) as e:
        parse_config(data, "cell.toml")
    msg = str(e.value)
    for expected in [
        "cell.nmae: unknown key (did you mean 'name'?)",
        "cameras[0].to_world: expected a 4x4",
        "cameras[1].sorce: unknown key (did you mean 'source'?)",
        "cameras[2].name: expected a non-empty string",
        "cameras[2].to_world: expected a rigid transform",
        "fusion.mode: expected one of paper, improved, got 'fast'",
        "fusion.staleness_s: expected a non-negative number, got 'long'",
        "fusion.lengths.window: expected an integer >= 2",
        "serial.telegram_version: expected 1 or 2, got 1.0",
        "fusion.max_people: expected a whole number 1..16, got 17",
        "fusion.confirm_frames: expected a whole number 1..100, got 2.5",
        "sim.people: expected a whole number 1..4, got 5",
    ]:
        assert expected in msg, expected
    assert msg.startswith("cell.toml: ")


def test_fusion_overrides_and_paper_lengths():
    cfg = parse_config(
        {
            "cameras": [{"name": "a", "to_world": EYE}],
            "fusion": {"mode": "paper", "staleness_s": 0.15, "lengths": {"preset": "paper"}},
        },
        "mem",
    )
    assert cfg.fusion.mode == "paper"
    assert cfg.fusion.staleness_s == 0.15
    assert cfg.fusion.lengths.max_ratio_std_sum == 0.1
    assert not cfg.fusion.lengths.robust


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[cell\nname=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_camera_source_mistakes_are_named(tmp_path):
    data = {
        "cameras": [
            {"name": "a", "to_world": EYE, "source": "oak"},
            {"name": "b", "to_world": EYE, "source": "oak", "serial": 1844, "rate_hz": 500},
            {"name": "c", "to_world": EYE, "source": "oak", "serial": "X", "nn_archive": "no.tar"},
            {"name": "d", "to_world": EYE, "source": "webcam"},
        ],
        "daemon": {"node": "box/1", "max_clock_offset_ms": -3},
    }
    with pytest.raises(ConfigError) as e:
        parse_config(data, "cell.toml", tmp_path / "cell.toml")
    msg = str(e.value)
    for expected in [
        "cameras[0].serial: expected the OAK device's serial number (MXID) as a string, got None",
        "cameras[1].serial: expected the OAK device's serial number (MXID) as a string, got 1844",
        "cameras[1].rate_hz: expected a frame rate 1..120 (Hz), got 500",
        f"cameras[2].nn_archive: expected an existing NN archive file, got '{tmp_path}/no.tar'",
        "cameras[3].source: expected one of sim, oak, replay, zenoh, video, frames, got 'webcam'",
        "daemon.node: expected a node name without '/' or '*', got 'box/1'",
        "daemon.max_clock_offset_ms: expected a positive number of milliseconds, got -3",
    ]:
        assert expected in msg, expected


def test_the_zones_example_is_the_builtin_cell_with_zones():
    cfg = load_config(ROOT / "config" / "zones-example.toml")
    base = load_config(ROOT / "config" / "skelfuse.toml")
    assert [c.name for c in cfg.cameras] == [c.name for c in base.cameras]
    assert cfg.safety.sets() == ["production", "setup"]
    assert [z.level for z in cfg.safety.zones_of("production")] == ["protective", "warning"]
    assert cfg.safety.zone_set == "production"


def test_the_cpu_wakeup_latency_is_microseconds_or_false():
    cams = [{"name": "a", "to_world": EYE}]
    assert parse_config({"cameras": cams}, "mem").daemon.cpu_wakeup_latency_us == 0
    off = parse_config({"cameras": cams, "daemon": {"cpu_wakeup_latency_us": False}}, "mem")
    assert off.daemon.cpu_wakeup_latency_us is None
    some = parse_config({"cameras": cams, "daemon": {"cpu_wakeup_latency_us": 100}}, "mem")
    assert some.daemon.cpu_wakeup_latency_us == 100
    for bad in (-1, True, "0", 1e3, 200_000):
        with pytest.raises(ConfigError) as e:
            parse_config({"cameras": cams, "daemon": {"cpu_wakeup_latency_us": bad}}, "c.toml")
        assert (
            "daemon.cpu_wakeup_latency_us: expected an integer 0..100000 (microseconds) or false"
            in str(e.value)
        )


def test_a_hand_shorter_than_its_own_radius_is_refused():
    """``hand_length_m`` runs from the wrist to the fingertips, so it cannot be shorter
    than the hand's radius; a longer one sets the hand capsule's reach."""
    cams = [{"name": "a", "to_world": EYE}]
    ok = parse_config({"cameras": cams, "safety": {"body": {"hand_length_m": 0.25}}}, "mem")
    assert ok.safety.body.hand_length_m == 0.25
    bad = {"body": {"hand_length_m": 0.04, "hand_radius_m": 0.06}}
    with pytest.raises(ConfigError) as e:
        parse_config({"cameras": cams, "safety": bad}, "c.toml")
    assert "safety.body.hand_length_m: expected at least hand_radius_m (0.06)" in str(e.value)
    assert "got 0.04" in str(e.value)


def test_a_still_bodys_radius_scale_or_speed_above_a_moving_ones_is_refused():
    """``radius_scale_slow`` applies to a still skeleton, ``radius_scale`` to a moving one:
    a still one's wider than a moving one's, or the slow speed above the full one, is a
    mistake named with both keys; below them they set the fuser's scales."""
    cams = [{"name": "a", "to_world": EYE}]
    fusion = {"radius_scale": 3.0, "radius_scale_slow": 1.5, "radius_full_m_s": 1.2}
    ok = parse_config({"cameras": cams, "fusion": fusion}, "mem")
    assert (ok.fusion.radius_scale, ok.fusion.radius_scale_slow) == (3.0, 1.5)
    assert ok.fusion.radius_full_m_s == 1.2
    for bad, says in (
        (
            {"radius_scale_slow": 3.5},
            "fusion.radius_scale_slow: expected at most fusion.radius_scale (2.8), got 3.5",
        ),
        (
            {"radius_slow_m_s": 2.0},
            "fusion.radius_slow_m_s: expected at most fusion.radius_full_m_s (1), got 2",
        ),
    ):
        with pytest.raises(ConfigError) as e:
            parse_config({"cameras": cams, "fusion": bad}, "c.toml")
        assert says in str(e.value)

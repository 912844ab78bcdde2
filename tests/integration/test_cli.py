"""The ``skelfuse`` command as a real process: fuse, check-config, sim, calibrate, live."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from skelfuse.calibrate import transform_error
from skelfuse.config import load_config
from skelfuse.sim.cell import default_cameras

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "skelfuse.toml"


def skelfuse(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skelfuse", *args], capture_output=True, text=True, timeout=timeout
    )


def test_help_lists_the_subcommands():
    r = skelfuse("--help")
    assert r.returncode == 0
    for cmd in ("run", "fuse", "calibrate", "bench", "sim", "check-config", "plc-monitor"):
        assert cmd in r.stdout


def test_sim_then_fuse_gives_one_line_per_observation(tmp_path, mocap_dir):
    """A real clip (CMU 131_02, 10 s) simulated, then fused (the paper's tasks run through
    the same path in the accuracy benchmark's test)."""
    obs, truth = tmp_path / "obs.jsonl", tmp_path / "truth.jsonl"
    clip = str(mocap_dir / "131_02.bvh")
    r = skelfuse("sim", "--task", clip, "--out", str(obs), "--truth", str(truth))
    assert r.returncode == 0, r.stderr
    out = tmp_path / "fused.jsonl"
    r = skelfuse("fuse", "--config", str(CONFIG), "--in", str(obs), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "frames/s" in r.stderr
    n_in = len(obs.read_text().splitlines())
    fused = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(fused) == n_in
    assert not fused[0]["valid"]
    assert fused[0]["joints"] == {}
    valid = [f for f in fused if f["valid"]]
    assert len(valid) > 0.8 * n_in
    link = valid[-1]["links"]["left_forearm"]
    assert set(link) == {"q", "length", "source"}
    assert abs(np.linalg.norm(link["q"]) - 1) < 1e-6
    truths = [json.loads(x) for x in truth.read_text().splitlines()]
    err = [
        np.linalg.norm(np.array(f["joints"]["left_wrist"]) - t["joints"]["left_wrist"])
        for f, t in zip(fused, truths, strict=True)
        if f["valid"] and "left_wrist" in f["joints"]  # left out while only bounded
    ]
    assert len(err) > 0.7 * len(valid)
    assert np.median(err) < 0.10
    # the same recording fused twice gives the same bytes
    out2 = tmp_path / "fused2.jsonl"
    skelfuse("fuse", "--config", str(CONFIG), "--in", str(obs), "--out", str(out2))
    assert out.read_bytes() == out2.read_bytes()


def test_sim_with_people_then_fuse_follows_each_person_by_id(tmp_path, mocap_dir):
    """``skelfuse sim --people 3``: people-form lines and everyone's truth; ``skelfuse
    fuse`` lists every person followed with a stable id, and each confirmed person's wrist
    lies near one true person's (the task's person moves as a real clip, CMU 131_02)."""
    obs, truth = tmp_path / "obs.jsonl", tmp_path / "truth.jsonl"
    clip = str(mocap_dir / "131_02.bvh")
    args = ("sim", "--task", clip, "--people", "3", "--out", str(obs), "--truth", str(truth))
    r = skelfuse(*args)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in obs.read_text().splitlines()]
    assert all("people" in x and "joints" not in x for x in lines)
    truths = [json.loads(x) for x in truth.read_text().splitlines()]
    assert [p["id"] for p in truths[0]["people"]] == [0, 1, 2]
    assert truths[0]["people"][0]["joints"] == truths[0]["joints"]
    out = tmp_path / "fused.jsonl"
    r = skelfuse("fuse", "--config", str(CONFIG), "--in", str(obs), "--out", str(out))
    assert r.returncode == 0, r.stderr
    fused = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(fused) == len(lines)
    late = fused[len(fused) // 2 :]
    who: dict[int, set[int]] = {}  # fused id -> the true people it was nearest to
    near = []
    for f, t in zip(late, truths[len(fused) // 2 :], strict=True):
        for p in f["persons"]:
            assert set(p) == {"id", "state", "valid", "joints", "radius", "links", "seen_by"}
            assert set(p["radius"]) == set(p["joints"])  # a radius for each joint given
            if p["state"] != "confirmed" or not p["valid"]:
                continue
            pelvis = np.array(p["joints"]["pelvis"])
            d = [np.linalg.norm(pelvis - q["joints"]["pelvis"]) for q in t["people"]]
            who.setdefault(p["id"], set()).add(int(np.argmin(d)))
            if "left_wrist" in p["joints"]:
                w = np.array(p["joints"]["left_wrist"])
                near.append(min(np.linalg.norm(w - q["joints"]["left_wrist"]) for q in t["people"]))
    assert set().union(*who.values()) == {0, 1, 2}  # everyone followed
    assert all(len(people) == 1 for people in who.values())  # no id covers two people
    assert np.median(near) < 0.10
    top = [f for f in late if f["valid"]]
    assert top
    assert all(f["joints"] for f in top)
    r = skelfuse("sim", "--out", str(tmp_path / "x.jsonl"), "--people", "5")
    assert r.returncode == 2
    assert "--people: expected 1..4, got 5" in r.stderr


def test_bad_recording_exits_2_naming_file_line_and_field(tmp_path):
    obs = tmp_path / "obs.jsonl"
    obs.write_text(
        '{"t": 1.0, "camera": "left", "joints": {}}\n{"t": 1.1, "camera": "centre", "joints": {}}\n'
    )
    r = skelfuse(
        "fuse", "--config", str(CONFIG), "--in", str(obs), "--out", str(tmp_path / "o.jsonl")
    )
    assert r.returncode == 2
    assert f"{obs}:2: field 'camera'" in r.stderr
    assert not (tmp_path / "o.jsonl").exists()  # no half-written output


def test_check_config_reports_problems_and_exit_code(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[cell]\nname = "x"\n[[cameras]]\nname = "a"\nto_wrold = 1\n')
    r = skelfuse("check-config", str(bad))
    assert r.returncode == 2
    assert "cameras[0].to_wrold: unknown key (did you mean 'to_world'?)" in r.stderr
    assert "cameras[0].to_world: expected a 4x4" in r.stderr
    r = skelfuse("check-config", str(CONFIG))
    assert r.returncode == 0
    assert "valid" in r.stdout


def test_calibrate_recovers_the_extrinsics_from_a_noisy_recording(tmp_path):
    obs = tmp_path / "obs.jsonl"
    r = skelfuse("sim", "--task", "static", "--touches", "1", "--out", str(obs))
    assert r.returncode == 0, r.stderr
    # start from a config whose right camera is off by 20 cm and some degrees
    text = CONFIG.read_text()
    right_row = "[0.926092360, 0.099838974, -0.363847661, 0.550000000]"
    assert text.count(right_row) == 1
    text = text.replace(right_row, "[0.926092360, 0.099838974, -0.363847661, 0.750000000]")
    start = tmp_path / "start.toml"
    start.write_text(text)
    truth = {c.name: c.to_world for c in default_cameras(2)}
    errs = {}
    residuals: dict[str, float | None] = {}
    for method in ("least-squares", "three-point"):
        out = tmp_path / f"{method}.toml"
        r = skelfuse(
            "calibrate",
            "--config",
            str(start),
            "--in",
            str(obs),
            "--out",
            str(out),
            "--method",
            method,
        )
        assert r.returncode == 0, r.stderr
        assert "residual RMS" in r.stderr
        assert "matched frames" in r.stderr
        cal = load_config(out)
        errs[method] = transform_error(cal.cameras[1].to_world, truth["right"])
        assert cal.cameras[0].calibration_residual_m is None  # the reference: not fitted
        residuals[method] = cal.cameras[1].calibration_residual_m
        assert "# The built-in simulated work cell" in out.read_text()  # comments kept
    # the record the CALIBRATED bit is judged by: the paper's three-point fit on noisy
    # tracker joints is over the 0.05 m limit (the daemon would say UNKNOWN), ours within
    assert 0.0 < (residuals["least-squares"] or 0.0) < 0.05
    assert (residuals["three-point"] or 0.0) > 0.05
    rot, trans = errs["least-squares"]
    assert rot < 1.0, errs
    assert trans < 0.02, errs
    assert errs["three-point"][0] > rot  # the paper's method, reported beside it


def test_calibrate_reference_camera_from_three_robot_points(tmp_path, mocap_dir):
    from skelfuse.geometry import transforms
    from skelfuse.sim import robot
    from skelfuse.sim.tasks import ROBOT_BASE

    left = default_cameras(2)[0].to_world
    world = robot.link_points(np.array(robot.TABLE2_JOINTS[7]), ROBOT_BASE)[[1, 2, 4]]
    cam = transforms.apply(transforms.invert(left), world)
    points = tmp_path / "robot.json"
    points.write_text(json.dumps({"world": world.tolist(), "camera": cam.tolist()}))
    obs = tmp_path / "obs.jsonl"
    clip = str(mocap_dir / "131_02.bvh")  # a real motion of 10 s
    assert skelfuse("sim", "--task", clip, "--out", str(obs)).returncode == 0
    out = tmp_path / "out.toml"

    def calibrate(robot_points: Path) -> subprocess.CompletedProcess[str]:
        return skelfuse(
            "calibrate",
            *("--config", str(CONFIG), "--in", str(obs), "--out", str(out)),
            *("--robot-points", str(robot_points)),
        )

    r = calibrate(points)
    assert r.returncode == 0, r.stderr
    assert "left -> world (robot-three-point)" in r.stderr
    rot, trans = transform_error(load_config(out).cameras[0].to_world, left)
    assert rot < 1e-6
    assert trans < 1e-6
    bad = tmp_path / "bad.json"
    bad.write_text('{"world": [[0, 0, 0]], "camera": []}')
    r = calibrate(bad)
    assert r.returncode == 2
    assert "3 points each" in r.stderr

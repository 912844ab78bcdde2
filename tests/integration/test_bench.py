"""Benchmarks end to end in their quick form: tables, JSON and the PNG plot."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from daemon_process import MAX_GAP_MS


def bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skelfuse", "bench", *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_accuracy_quick_writes_tables_json_and_plot(tmp_path: Path):
    r = bench("accuracy", "--quick", "--no-mocap", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "[accuracy] 2/2" in r.stderr  # progress
    assert "static: wrist error" in r.stdout
    assert "dynamic: wrist error" in r.stdout
    data = json.loads((tmp_path / "accuracy.json").read_text())
    row = data["summary"]["dynamic"]["mediapipe_2d"]
    assert row["improved"]["n"] > 100
    assert row["improved"]["fused"][0] < row["improved"]["mean_baseline"][0]
    for name in ("accuracy.png", "accuracy_speed.png"):
        png = (tmp_path / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(png) > 10_000
    assert "static: wrist error by true wrist speed" in r.stdout
    assert "static: fused wrist error tail" in r.stdout
    tail = data["summary"]["static"]["mediapipe_2d"]["spikes"]["improved"]
    assert 0.0 < tail["p99_cm"] <= tail["max_cm"]
    assert tail["longest_run_over_30cm"] <= tail["over_30cm"]
    speed = data["speed"]["static"]["mediapipe_2d"]
    still = speed["wrist"]["improved:fused"]["0-0.5 m/s"]
    assert still["n"] > 100
    assert 0.9 < still["coverage"] <= 1.0
    assert still["better_camera_improved"] in ("left", "right")
    assert abs(sum(speed["distribution"].values()) - 1.0) < 1e-9
    assert set(speed["elbow"]) == set(speed["wrist"])
    assert 0.0 <= speed["lag_ms"]["improved:fused"] <= 250.0


def test_speed_quick_writes_json(tmp_path: Path):
    r = bench("speed", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "speed.json").read_text())
    assert data["push_2cam_paper"]["median_us"] > 0
    assert data["fuse_file_improved"]["frames_per_s_median"] > 100


def test_latency_quick_writes_json(tmp_path: Path):
    r = bench("latency", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "latency.json").read_text())
    assert data["observations"] > 500
    assert data["arrival_to_telegram_write"]["n"] > 100
    assert data["arrival_to_zenoh_put"]["n"] == data["observations"]
    assert 0.0 < data["cpu_share_of_one_core"] < 2.0
    by_thread = data["cpu_share_by_thread"]
    assert "MainThread" in by_thread
    assert "replay" in by_thread
    assert all(v >= 0.0 for v in by_thread.values())
    # per thread from /proc in 10 ms ticks, the whole from getrusage: equal up to the ticks
    assert sum(by_thread.values()) <= data["cpu_share_of_one_core"] + 0.03
    free, busy = (data[f"arrival_to_telegram_write_line_{k}"]["n"] for k in ("free", "busy"))
    assert free + busy == data["arrival_to_telegram_write"]["n"]
    assert "line time of a telegram" in r.stdout
    stages = data["stages"]
    assert set(stages) == {"queue", "push", "judge", "telegram", "outputs"}
    assert all(v["n"] == data["observations"] for v in stages.values())
    assert sum(v["median_ms"] for v in stages.values()) > 0.0
    assert "stage push" in r.stdout


def test_soak_quick_samples_memory_threads_and_reloads(tmp_path: Path):
    r = bench("soak", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "soak.json").read_text())
    assert len(data["samples"]) >= 3
    assert data["samples"][-1]["reloads"] >= 4  # reloads went through (every 2 s)
    assert data["telegram_faults"] == {}
    assert data["max_gap_ms"] < MAX_GAP_MS  # the serial thread fills longer gaps itself
    assert data["threads_range"][1] - data["threads_range"][0] <= 1
    assert (tmp_path / "soak.png").stat().st_size > 10_000


def test_safety_quick_has_no_false_clear_and_stops_within_a_frame(tmp_path: Path):
    r = bench("safety", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr  # exit 1 would mean a false CLEAR
    assert "[safety] round 1 walk_in" in r.stderr  # progress
    data = json.loads((tmp_path / "safety.json").read_text())
    summary = data["summary"]
    assert set(summary) == {
        "walk_in",
        "reach_in",
        "hidden_inside",
        "camera_faults",
        "robot_approach",
        "walk_past",
        "edge_walk",
        "worker_and_passer",
        "two_walk_past",
        "two_swap",
        "enter_while_hidden",
        "side_by_side",
    }
    assert data["false_clear"] == 0
    assert data["far_joint_frames"] == 0  # no valid fused joint 0.5 m off in any scenario
    assert data["total_fused_frames"] > 3000
    for name in ("walk_in", "reach_in", "robot_approach", "edge_walk"):
        assert summary[name]["entries"] > 0, name
        assert summary[name]["max_fused_frames_late"] == 0, name  # STOP in the entry frame
    assert summary["edge_walk"]["entries"] >= 6  # into the edge zones, at 1.75 and 2.4 m
    assert summary["walk_past"]["entries"] == 0
    for name, row in summary.items():  # the availability columns (issue "availability")
        assert 0.0 <= row["stop_far_rate"] <= row["false_stop_rate"] <= 1.0, name
        assert 0.0 <= row["unknown_settled_rate"] <= 1.0, name
        assert 0.0 <= row["unknown_in_view_rate"] <= 1.0, name
        # every UNKNOWN frame while clear has its cause, and no digits split a cause
        causes = row["unknown_causes"]  # [cause, share], largest first
        shares = [share for _, share in causes]
        assert sum(shares) == pytest.approx(row["false_unknown_rate"]), name
        assert shares == sorted(shares, reverse=True), name
        assert not any(ch.isdigit() for cause, _ in causes for ch in cause), name
    # nobody leaves the views while walking or reaching in: the same frames either way;
    # walking out across the views' edges the in-view part leaves the lost person out
    for name in ("walk_in", "reach_in", "walk_past"):
        row = summary[name]
        assert row["unknown_in_view_rate"] == row["unknown_settled_rate"], name
    edge = summary["edge_walk"]
    assert edge["unknown_in_view_rate"] < edge["unknown_settled_rate"]
    held = [c for row in summary.values() for c, _ in row["unknown_causes"] if "held after: " in c]
    assert held
    assert "STOP >= 0.3 m out" in r.stdout
    png = (tmp_path / "safety.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_people_quick_keeps_every_id_and_writes_json_and_plot(tmp_path: Path):
    """``bench people --quick``: people crossing behind the worker, 2 and 4 cameras: no id
    switch, no duplicate, every person fused near their truth and within 1.2 x their own
    wrist error alone in the cell (the issue's goal), both wrists vouched for while the
    cameras see them; the figures in JSON, the tracks in a PNG."""
    r = bench("people", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "[people] 1/" in r.stderr  # progress
    data = json.loads((tmp_path / "people.json").read_text())
    assert set(data["scenes"]) == {
        "2 people x 2 cameras",
        "3 people x 2 cameras",
        "4 people x 4 cameras",
    }
    for name, scene in data["scenes"].items():
        assert scene["id_switches"] == 0, name
        assert scene["duplicates"] == 0, name
        assert scene["ids_used"] <= len(scene["per_person"]) + 1, name
        for person in scene["per_person"]:
            assert person["wrist_error_cm"] is not None, (name, person)
            assert person["wrist_error_cm"] < 10.0, (name, person)
        assert scene["worker_vs_alone"] <= 1.2, name
        # each person against themselves alone in the cell (the single-person fuser on
        # their own task): the worker's figure, and each passer-by's own walk
        for k, person in enumerate(scene["per_person"]):
            cameras = name.split(" x ")[1].split()[0]
            who = "1 person" if k == 0 else f"passer-by {k}"
            alone = data["alone"] if k == 0 else data["passers_alone"]
            own = alone[f"{who} x {cameras} cameras"]["wrist_error_cm"]
            assert person["alone_wrist_error_cm"] == own, (name, k)
            ratio = person["wrist_error_cm"] / person["alone_wrist_error_cm"]
            assert person["vs_alone"] == pytest.approx(ratio, abs=1e-3), (name, k)
            assert person["vs_alone"] <= 1.2, (name, k)
        # people hide each other's arms; while some camera sees each wrist's chain, the
        # fusion vouches for both wrists (the coverage goal's 90 %, what it can do)
        assert 0.0 < scene["wrists_observable"] < 1.0, name
        assert scene["coverage"] < scene["coverage_while_observable"] <= 1.0, name
        assert scene["coverage_while_observable"] >= 0.9, name
    assert set(data["alone"]) == {"1 person x 2 cameras", "1 person x 4 cameras"}
    assert set(data["passers_alone"]) == {
        f"passer-by {k} x {c} cameras" for k, c in ((1, 2), (2, 2), (1, 4), (2, 4), (3, 4))
    }
    png = (tmp_path / "people.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_pose_quick_reports_latency_tracking_and_two_cameras(tmp_path: Path):
    video = Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "person.avi"
    if not video.is_file():
        import pytest

        pytest.skip(f"the real video is not present at {video}")
    r = bench("pose", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "[pose] 4/4" in r.stderr  # progress
    data = json.loads((tmp_path / "pose.json").read_text())
    assert data["tracked"]["n"] >= 100
    assert data["detector_plus_landmark"]["median_ms"] > 0
    assert data["detector_share_when_tracking"] < 0.5  # tracking holds: the detector is rare
    for key in ("two_cameras_detector_at_once", "two_cameras_staggered"):
        assert len(data[key]["per_camera"]) == 2
        assert min(data[key]["detector_runs"]) >= 1
    assert data["peak_resident_memory_mb"] > 50


@pytest.fixture(scope="module")
def radii_quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """One ``bench radii --quick`` run (its output folder and stderr) for the tests below."""
    out = tmp_path_factory.mktemp("radii")
    r = bench("radii", "--quick", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    return out, r.stderr


def test_radii_quick_calibrates_a_scale_and_reports_coverage_per_speed_band(
    radii_quick: tuple[Path, str],
):
    out, stderr = radii_quick
    assert "[radii] 1/" in stderr  # progress
    data = json.loads((out / "radii.json").read_text())
    assert data["frames"] > 1000
    assert data["calibrated_scale"] >= 0.0  # the quick motions are easy: maybe none needed
    cal = data["coverage_calibrated"]
    assert cal["all"] >= 0.999  # by construction on its own frames
    bands = [k for k in cal if k != "all"]
    assert "0-0.5 m/s" in bands
    assert sum(cal[b]["frames"] for b in bands) <= data["frames"]
    # the configured scales' coverage is what they give, not the calibrated ones'
    conf = data["coverage_configured"]["all"]
    if (
        data["configured_scale"] >= data["calibrated_scale"]
        and data["configured_slow_scale"] >= data["calibrated_slow_scale"]
    ):
        assert conf >= cal["all"]
    # per pace: every frame at the scale the fuser used, slow ones covered to the last
    pace = data["coverage_per_pace"]
    assert set(pace) == {"slow", "between", "full"}
    assert sum(v["frames"] for v in pace.values()) == data["frames"]
    assert pace["slow"]["frames"] > 0
    assert pace["full"]["frames"] > 0
    assert data["calibrated_slow_scale"] <= data["configured_slow_scale"]
    assert all(0.0 < v < 2.0 for v in data["median_radius_m"].values())
    assert (out / "radii.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_radii_with_another_seed_draws_the_calibration_motions_anew(
    tmp_path: Path, radii_quick: tuple[Path, str]
):
    """``--seed N`` scores the same motions drawn anew (a check that a calibrated scale
    holds beyond its own frames): other radii, the same report (seed 0 is the default)."""
    runs = {"0": json.loads((radii_quick[0] / "radii.json").read_text())}
    r = bench("radii", "--quick", "--seed", "700", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    runs["700"] = json.loads((tmp_path / "radii.json").read_text())
    assert runs["0"]["median_radius_m"] != runs["700"]["median_radius_m"]
    assert runs["0"].keys() == runs["700"].keys()


def test_safety_runs_a_layout_with_more_cameras_and_refuses_one_the_cell_cannot_mount():
    """``--cameras 4``: every scenario's cell has the four cameras (each frame of each is
    fused: twice the fused frames of two cameras in the same motion) and the truth is
    never reported CLEAR; nine cameras cannot be mounted in the simulated cell: exit 2
    naming the option."""
    from dataclasses import replace

    from skelfuse.bench import safety

    walk = next(sc for sc in safety.scenarios(0, 1) if sc.name == "walk_past")
    two = safety.run_scenario(walk, 0)
    four = safety.run_scenario(replace(walk, cameras=4), 0)
    assert four["false_clear"] == two["false_clear"] == 0
    assert 1.8 < four["fused_frames"] / two["fused_frames"] < 2.2
    r = bench("safety", "--quick", "--cameras", "9")
    assert r.returncode == 2
    assert "--cameras: expected 1 to 8 simulated cameras, got '9'" in r.stderr

"""BlazePose on real photos with onnxruntime: the joints land on the person (reference
points read off the images and checked by drawing them), the --json format, bad images."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from skelfuse.pose.blazepose import BlazePose
from skelfuse.pose.build import MODELS
from skelfuse.pose.images import read_rgb

COCO = Path(__file__).resolve().parents[3] / "shared" / "data" / "photos" / "coco"
BUILT = MODELS / "build"

# Reference points (x, y in pixels) read off the photos by hand and checked by drawing them.
REFERENCE = {
    # a boy fielding a ball, side view, arms forward
    "COCO_val2014_000000000474.jpg": {
        "left_shoulder": (196, 157),
        "left_elbow": (170, 227),
        "left_wrist": (102, 270),
        "left_hip": (270, 276),
        "right_hip": (266, 270),
    },
    # the man sitting on the sofa at the left
    "COCO_val2014_000000000241.jpg": {
        "left_shoulder": (98, 333),
        "right_shoulder": (20, 330),
        "left_elbow": (120, 389),
        "left_wrist": (114, 437),
        "left_hip": (83, 428),
        "right_hip": (38, 437),
    },
}
TOLERANCE_PX = 30


@pytest.fixture(scope="module")
def model() -> BlazePose:
    if not (BUILT / "pose_landmark_full.onnx").is_file():
        pytest.fail(f"{BUILT}: models not built; `make setup` builds them")
    return BlazePose(BUILT)


def _photo(name: str) -> Path:
    p = COCO / name
    if not p.is_file():
        pytest.skip(f"real photos not present at {COCO}")
    return p


def test_the_astronaut(model: BlazePose):
    """skimage's astronaut: an upper body, the hips below the frame."""
    from skimage import data

    from skelfuse.pose.blazepose import BLAZEPOSE_NAMES

    model.reset()
    pose = model(np.ascontiguousarray(data.astronaut()))
    assert pose is not None
    reference = {
        "left_shoulder": (310, 238),
        "right_shoulder": (118, 220),
        "right_elbow": (75, 365),
    }
    for joint, (x, y) in reference.items():
        got = pose.keypoints[BLAZEPOSE_NAMES.index(joint), :2]
        assert np.hypot(got[0] - x, got[1] - y) < TOLERANCE_PX, (joint, got, (x, y))


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_joints_land_on_the_person_in_real_photos(model: BlazePose, name: str):
    from skelfuse.pose.blazepose import BLAZEPOSE_NAMES

    model.reset()
    pose = model(read_rgb(_photo(name)))
    assert pose is not None
    assert pose.presence > 0.9
    for joint, (x, y) in REFERENCE[name].items():
        got = pose.keypoints[BLAZEPOSE_NAMES.index(joint), :2]
        assert np.hypot(got[0] - x, got[1] - y) < TOLERANCE_PX, (joint, got, (x, y))


def test_nobody_in_a_plain_image(model: BlazePose):
    model.reset()
    assert model(np.full((480, 640, 3), 128, np.uint8)) is None


def test_pose_json_lines_and_drawing(tmp_path: Path):
    photo = _photo("COCO_val2014_000000000474.jpg")
    empty = tmp_path / "wall.png"
    Image.fromarray(np.full((240, 320, 3), 200, np.uint8)).save(empty)
    out = tmp_path / "drawn.png"
    cmd = ["pose", str(photo), str(empty), "--json", "--draw", str(out)]
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", *cmd], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]  # stdout holds only these lines
    assert [x["image"] for x in lines] == [str(photo), str(empty)]
    first, second = lines
    assert (first["width"], first["height"]) == (333, 500)
    (person,) = first["persons"]
    assert 0.9 < person["presence"] <= 1.0
    assert len(person["keypoints"]) == 33
    x, y, vis = person["keypoints"]["left_shoulder"]
    assert np.hypot(x - 196, y - 157) < TOLERANCE_PX
    assert 0.0 <= vis <= 1.0
    assert person["joints"]["left_shoulder"] == person["keypoints"]["left_shoulder"][:2]
    assert "pelvis" in person["joints"]  # derived, as the fusion core does
    assert len(person["world"]["left_hip"]) == 3
    assert second["persons"] == []
    for name in (photo.stem, empty.stem):
        png = (tmp_path / f"drawn_{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bad_image_is_named_and_exits_2(tmp_path: Path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg at all")
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "pose", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert f"{bad}: not an image this build can read" in r.stderr


def test_one_detector_at_a_time_across_cameras(model: BlazePose):
    from skelfuse.pose.blazepose import DetectorTurn

    turn = DetectorTurn()
    image = read_rgb(_photo("COCO_val2014_000000000474.jpg"))
    model.reset()
    with turn._lock:  # another camera is re-acquiring right now
        ran, pose = turn.run(model, image)
    assert (ran, pose, turn.skipped) == (False, None, 1)  # skipped, not "nobody seen"
    ran, pose = turn.run(model, image)  # the turn is free: detector + landmarks
    assert ran
    assert pose is not None
    assert pose.from_detector
    with turn._lock:  # tracking needs no turn
        ran, pose = turn.run(model, image)
    assert ran
    assert pose is not None
    assert not pose.from_detector


def test_several_people_each_get_their_own_region_and_are_tracked():
    """Three young women side by side (COCO 000536): three people, each once, their hips
    apart; the next frame tracks all three without the detector, which runs again only
    after ``detect_every`` frames to look for newcomers."""
    image = read_rgb(_photo("COCO_val2014_000000000536.jpg"))
    model = BlazePose(BUILT, max_people=5, detect_every=4)
    poses = model.people(image)
    assert len(poses) == 3
    assert all(p.presence > 0.8 and p.from_detector for p in poses)
    hips = sorted(float(p.keypoints[[23, 24], 0].mean()) for p in poses)
    assert min(np.diff(hips)) > 50  # three people, not one found thrice
    assert model.detector_runs == 1
    again = model.people(image)
    assert len(again) == 3
    assert not any(p.from_detector for p in again)
    assert model.detector_runs == 1
    for _ in range(3):
        model.people(image)
    assert model.detector_runs == 2  # the periodic look for newcomers
    assert len(model.tracked) == 3  # who was tracked is not found twice
    single = BlazePose(BUILT)
    assert single(image) is not None
    assert len(single.tracked) == 1


def test_a_camera_that_cannot_take_the_detector_turn_still_tracks_its_people():
    from skelfuse.pose.blazepose import DetectorTurn

    image = read_rgb(_photo("COCO_val2014_000000000536.jpg"))
    model = BlazePose(BUILT, max_people=5, detect_every=1)
    turn = DetectorTurn()
    ran, poses = turn.run_people(model, image)
    assert ran
    assert len(poses) == 3
    with turn._lock:  # another camera is detecting; this one wants to look for newcomers
        ran, poses = turn.run_people(model, image)
    assert ran
    assert len(poses) == 3  # tracked all the same
    assert model.detector_runs == 1
    assert turn.skipped == 0


def test_pose_lists_every_person_of_a_group_photo():
    photo = _photo("COCO_val2014_000000000536.jpg")
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "pose", str(photo), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    (line,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(line["persons"]) == 3
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "pose", str(photo)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "3 people (presence" in r.stdout

"""The BlazePose model build: our TFLite -> ONNX conversion matches TFLite (ai-edge-litert)
on real photos, and a failing step says which and why."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from skelfuse.pose.build import MODELS, BuildError, build, default_photos

ROOT = Path(__file__).resolve().parents[2]


def test_the_converted_models_match_tflite_on_real_photos(tmp_path: Path):
    report = build(out=tmp_path)  # the wheel comes from the cache make setup filled
    assert len(report["photos"]) >= 1
    tol = report["relative_tolerance"]
    for name in ("pose_detection", "pose_landmark_full"):
        outs = report["models"][name]["outputs"]
        assert outs, name
        for out, v in outs.items():
            assert v["max_abs_diff"] <= tol * v["scale"], (name, out, v)
    assert json.loads((tmp_path / "check.json").read_text())["models"].keys() == {
        "pose_detection",
        "pose_landmark_full",
    }
    # the layouts of the manifest: NHWC in, the landmark tensor 39 x 5
    sess = ort.InferenceSession(str(tmp_path / "pose_landmark_full.onnx"))
    assert sess.get_inputs()[0].shape == [1, 256, 256, 3]
    res = dict(
        zip(
            [o.name for o in sess.get_outputs()],
            sess.run(None, {sess.get_inputs()[0].name: np.zeros((1, 256, 256, 3), np.float32)}),
            strict=True,
        )
    )
    assert res["Identity"].shape == (1, 195)
    assert res["Identity_3"].shape == (1, 64, 64, 39)
    det = ort.InferenceSession(str(tmp_path / "pose_detection.onnx"))
    assert det.get_inputs()[0].shape == [1, 224, 224, 3]


def test_default_photos_are_real_photos_of_people():
    photos = default_photos()
    assert photos
    assert all(p.suffix == ".jpg" and p.stat().st_size > 10_000 for p in photos)


def test_a_wrong_checksum_names_the_extract_step(tmp_path: Path):
    text = (MODELS / "manifest.toml").read_text()
    bad = tmp_path / "manifest.toml"
    bad.write_text(text.replace("9ba9dd3d42efaaba", "0000000000000000", 1))
    expected = (
        r"step 'extract' failed: .*pose_detection.tflite: 2959046 bytes, "
        r"sha256 9ba9dd3d42efaaba.*the manifest expects"
    )
    with pytest.raises(BuildError, match=expected):
        build(out=tmp_path / "out", manifest_path=bad)


def test_a_failed_download_names_the_download_step(tmp_path: Path):
    text = (MODELS / "manifest.toml").read_text()
    bad = tmp_path / "manifest.toml"
    bad.write_text(
        text.replace('package = "mediapipe==0.10.21"', 'package = "mediapipe==0.0.0.0.1"')
    )
    empty = tmp_path / "cache"
    with pytest.raises(BuildError, match=r"step 'download' failed: pip download mediapipe==0\.0"):
        build(out=tmp_path / "out", manifest_path=bad, cache=empty)
    assert not list(empty.glob("*.whl"))


def test_the_wheel_is_taken_by_its_hash_only(tmp_path: Path):
    """A cached file that is not the manifest's wheel is fetched anew; a wheel whose hash
    is not the manifest's is refused by pip and nothing of it is kept."""
    text = (MODELS / "manifest.toml").read_text()
    cache = tmp_path / "cache"
    cache.mkdir()
    name = "mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl"
    assert f'wheel = "{name}"' in text
    (cache / name).write_bytes(b"not the wheel")
    build(out=tmp_path / "out", cache=cache)
    assert (cache / name).stat().st_size > 30_000_000
    assert (tmp_path / "out" / "pose_detection.onnx").is_file()
    bad = tmp_path / "manifest.toml"
    bad.write_text(text.replace("05dc4a9e593655a7", "0000000000000000", 1))
    (cache / name).unlink()
    with pytest.raises(
        BuildError,
        match=r"step 'download' failed: .*sha256 is not the manifest's wheel_sha256 0000",
    ):
        build(out=tmp_path / "out2", manifest_path=bad, cache=cache)
    assert not list(cache.glob("*.whl"))

"""``skelfuse build-models`` (``make models``): the BlazePose ONNX files, step by step.

1. download the mediapipe wheel with pip by its sha256 (cached in ``models/cache/``);
2. extract the two TFLite files and check their size and sha256 against
   ``models/manifest.toml``;
3. convert each to ONNX (:mod:`skelfuse.pose.convert`);
4. check the ONNX outputs against TFLite run with ai-edge-litert on real photos, within
   the manifest's tolerance; the figures go to ``models/build/check.json``.

A failing step raises :class:`BuildError` naming the step and why (exit 1).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skelfuse.errors import SkelfuseError

ROOT = Path(__file__).resolve().parents[3]
MODELS = ROOT / "models"


def models_dir() -> Path:
    """Where the built ONNX files are: ``$SKELFUSE_MODELS`` (an installed service:
    /opt/skelfuse/share/models), else ``models/build`` of the source tree."""
    env = os.environ.get("SKELFUSE_MODELS")
    return Path(env) if env else MODELS / "build"


class BuildError(SkelfuseError):
    """A step of the model build failed."""

    def __init__(self, step: str, why: str) -> None:
        super().__init__(f"models: step '{step}' failed: {why}")
        self.step = step


def default_photos() -> list[Path]:
    """Real photos of people: the shared COCO set where present, else matplotlib's own
    sample photo (Grace Hopper), which every installation has."""
    coco = ROOT.parent / "shared" / "data" / "photos" / "coco"
    found = sorted(coco.glob("*.jpg")) if coco.is_dir() else []
    if found:
        return found[:6]
    import matplotlib.cbook

    return [Path(str(matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)))]


def _say(step: int, what: str) -> None:
    sys.stderr.write(f"[models] {step}/4 {what}\n")
    sys.stderr.flush()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _wheel(manifest: dict[str, Any], cache: Path) -> Path:
    """The manifest's one wheel file, by its sha256 (a cached copy is checked too). The
    wheel is only a zip of the model files, so the same x86_64 file serves every machine
    (mediapipe 0.10.21 has no aarch64 wheel): pip is asked for that platform's file."""
    source = manifest["source"]
    path: Path = cache / str(source["wheel"])
    if path.is_file():
        got = _sha256(path)
        if got == source["wheel_sha256"]:
            return path
        path.unlink()  # a damaged or foreign file: fetched again below
    cache.mkdir(parents=True, exist_ok=True)
    pin = cache / "pin.txt"
    pin.write_text(f"{source['package']} --hash=sha256:{source['wheel_sha256']}\n")
    cmd = [
        sys.executable,
        "-m",
        "pip",
        "download",
        "--disable-pip-version-check",
        "--no-deps",
        "--only-binary",
        ":all:",
        "--require-hashes",
        *source["wheel_platform"].split(),
        "-q",
        "-d",
        str(cache),
        "-r",
        str(pin),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not path.is_file():
        why = r.stderr.strip()[-500:] or f"no {path.name} came"
        if "DO NOT MATCH THE HASHES" in r.stderr:
            why = f"the file's sha256 is not the manifest's wheel_sha256 {source['wheel_sha256']}"
        raise BuildError("download", f"pip download {source['package']}: {why}")
    return path


def _image(path: Path, size: int, signed: bool) -> NDArray[np.float32]:
    """A photo letterboxed to ``size`` square as the models take it: RGB in [0, 1] (or
    [-1, 1]), NHWC batch of 1."""
    from skelfuse.pose.blazepose import letterbox
    from skelfuse.pose.images import read_rgb

    x = letterbox(read_rgb(path), size)[0][None]
    return (x * 2.0 - 1.0) if signed else x


def check(tflite_bytes: bytes, onnx_path: Path, photos: list[Path], signed: bool) -> dict[str, Any]:
    """Max abs difference per output between ONNX (onnxruntime) and TFLite (ai-edge-litert)."""
    import onnxruntime as ort
    from ai_edge_litert.interpreter import Interpreter

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    it = Interpreter(model_content=tflite_bytes)
    it.allocate_tensors()
    inp = it.get_input_details()[0]
    size = int(inp["shape"][1])
    worst: dict[str, dict[str, float]] = {}
    for photo in photos:
        x = _image(photo, size, signed)
        it.set_tensor(inp["index"], x)
        it.invoke()
        ref = {d["name"]: it.get_tensor(d["index"]) for d in it.get_output_details()}
        got = sess.run(None, {sess.get_inputs()[0].name: x})
        for out, value in zip(sess.get_outputs(), got, strict=True):
            r = ref[out.name]
            diff = float(np.abs(value - r).max())
            scale = max(1.0, float(np.abs(r).max()))
            w = worst.setdefault(out.name, {"max_abs_diff": 0.0, "scale": 0.0})
            w["max_abs_diff"] = max(w["max_abs_diff"], diff)
            w["scale"] = max(w["scale"], scale)
    return worst


def build(
    out: Path | None = None,
    photos: list[Path] | None = None,
    manifest_path: Path = MODELS / "manifest.toml",
    cache: Path = MODELS / "cache",
) -> dict[str, Any]:
    """Build (or rebuild) every model of the manifest into ``out`` (default models/build)."""
    from skelfuse.pose.convert import ConversionError, convert

    manifest = tomllib.loads(manifest_path.read_text())
    out = out or MODELS / "build"
    out.mkdir(parents=True, exist_ok=True)
    photos = photos or default_photos()
    tol = float(manifest["check"]["relative_tolerance"])
    started = time.monotonic()
    _say(1, f"download {manifest['source']['package']} (cached in models/cache)")
    wheel = _wheel(manifest, cache)
    report: dict[str, Any] = {
        "wheel": wheel.name,
        "photos": [p.name for p in photos],
        "relative_tolerance": tol,
        "models": {},
    }
    with zipfile.ZipFile(wheel) as z:
        for name, m in manifest["models"].items():
            _say(2, f"extract {m['member']}")
            try:
                data = z.read(m["member"])
            except KeyError:
                raise BuildError("extract", f"{wheel.name} has no {m['member']}") from None
            digest = hashlib.sha256(data).hexdigest()
            if len(data) != m["size"] or digest != m["sha256"]:
                raise BuildError(
                    "extract",
                    f"{m['member']}: {len(data)} bytes, sha256 {digest}; "
                    f"the manifest expects {m['size']} bytes, {m['sha256']}",
                )
            _say(3, f"convert {name} to ONNX")
            try:
                model = convert(data)
            except ConversionError as e:
                raise BuildError("convert", f"{name}: {e}") from e
            target = out / m["onnx"]
            target.write_bytes(model.SerializeToString())
            _say(4, f"check {name} against TFLite on {len(photos)} real photo(s)")
            worst = check(data, target, photos, signed=name == "pose_detection")
            bad = {k: v for k, v in worst.items() if v["max_abs_diff"] > tol * v["scale"]}
            report["models"][name] = {
                "onnx": target.name,
                "sha256_source": digest,
                "outputs": worst,
            }
            if bad:
                target.unlink()
                raise BuildError(
                    "check", f"{name}: outputs differ from TFLite beyond {tol} x scale: {bad}"
                )
    report["seconds"] = round(time.monotonic() - started, 1)
    (out / "check.json").write_text(json.dumps(report, indent=2) + "\n")
    sys.stderr.write(
        f"[models] built {', '.join(manifest['models'])} in {report['seconds']} s; "
        f"check figures in {out / 'check.json'}\n"
    )
    return report

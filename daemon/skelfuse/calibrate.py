"""``skelfuse calibrate``: camera extrinsics from a recording, written into a cell config.

Frames of two cameras are matched in time (within half a frame, 15 ms); each camera is
fitted to the reference camera, whose ``to_world`` is trusted (or computed from three
robot points). The updated config keeps the input's comments and layout (tomlkit).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import tomlkit
from numpy.typing import NDArray

from skelfuse.config import load_config
from skelfuse.errors import FatalError, InputError
from skelfuse.geometry import calibration, transforms
from skelfuse.observation import Observation, read_observations
from skelfuse.skeleton import Joint, derive_joints

F64 = NDArray[np.float64]
MATCH_WINDOW_S = 0.015
_CALIBRATION_JOINTS = np.array([j for j in Joint if j not in (Joint.SPINE,)])


def matched_frames(
    obs: list[Observation], a: str, b: str, window_s: float = MATCH_WINDOW_S
) -> list[tuple[F64, F64]]:
    """Pairs of (camera a joints, camera b joints) whose capture times are within window."""
    fa = [o for o in obs if o.camera == a]
    fb = [o for o in obs if o.camera == b]
    tb = np.array([o.t for o in fb])
    pairs: list[tuple[F64, F64]] = []
    if tb.size == 0:
        return pairs
    for o in fa:
        i = int(np.argmin(np.abs(tb - o.t)))
        if abs(tb[i] - o.t) <= window_s:
            pairs.append((derive_joints(o.joints), derive_joints(fb[i].joints)))
    return pairs


def _robot_points(path: Path) -> tuple[F64, F64]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(str(path), f"cannot read robot points: {e}") from None
    try:
        world = np.array(data["world"], dtype=np.float64)
        camera = np.array(data["camera"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise InputError(
            str(path), "expected {'world': [[x,y,z]x3], 'camera': [[x,y,z]x3]}"
        ) from None
    if world.shape != (3, 3) or camera.shape != (3, 3):
        raise InputError(
            str(path),
            f"'world' and 'camera' must be 3 points each, got {world.shape}, {camera.shape}",
        )
    return world, camera


def calibrate_recording(
    config_path: Path,
    recording: Path,
    out: Path,
    method: str,
    reference: str | None,
    robot_points: Path | None,
) -> dict[str, calibration.Calibration]:
    """Fit every camera to the reference one and write the config to ``out``."""
    cfg = load_config(config_path)
    names = [c.name for c in cfg.cameras]
    ref = reference or names[0]
    if ref not in names:
        raise FatalError(f"--reference: expected one of {', '.join(names)}, got {ref!r}")
    try:
        with recording.open() as f:
            obs = list(read_observations(f, str(recording), names))
    except OSError as e:
        raise InputError(str(recording), f"cannot read: {e.strerror}") from None
    to_world = {c.name: c.to_world for c in cfg.cameras}
    results: dict[str, calibration.Calibration] = {}
    if robot_points is not None:
        world, cam = _robot_points(robot_points)
        res = calibration.robot_three_point(world, cam)
        to_world[ref] = res.transform
        results[ref] = res
        _report(ref, "world", res)
    others = [n for n in names if n != ref]
    for k, name in enumerate(others, start=1):
        pairs = matched_frames(obs, ref, name)
        print(f"[calibrate] {k}/{len(others)} {name}: {len(pairs)} matched frames", file=sys.stderr)
        if not pairs:
            raise InputError(
                str(recording),
                f"no frames of {ref!r} and {name!r} within {MATCH_WINDOW_S * 1000:.0f} ms",
            )
        A = np.array([p[0] for p in pairs])
        B = np.array([p[1] for p in pairs])
        if method == "three-point":
            sel = [Joint.PELVIS, Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
            res = calibration.three_point_camera_to_camera(A[:, sel], B[:, sel])
        else:
            res = calibration.robust_rigid_fit(
                B[:, _CALIBRATION_JOINTS].reshape(-1, 3), A[:, _CALIBRATION_JOINTS].reshape(-1, 3)
            )
        to_world[name] = to_world[ref] @ res.transform
        results[name] = res
        _report(name, ref, res)
    doc = tomlkit.parse(config_path.read_text())
    for table in doc["cameras"]:
        T = to_world[str(table["name"])]
        arr = tomlkit.array()
        arr.multiline(True)
        for row in T:
            arr.append([round(float(x), 9) for x in row])
        table["to_world"] = arr
        fitted = results.get(str(table["name"]))
        if fitted is not None:  # the record the daemon's CALIBRATED bit is judged by
            table["calibration_residual_m"] = round(float(fitted.residual_rms_m), 4)
    out.write_text(tomlkit.dumps(doc))
    print(f"wrote {out}", file=sys.stderr)
    return results


def _report(name: str, to: str, res: calibration.Calibration) -> None:
    print(
        f"  {name} -> {to} ({res.method}): residual RMS {100 * res.residual_rms_m:.1f} cm, "
        f"median {100 * res.residual_median_m:.1f} cm, {res.n_inliers}/{res.n_points} points kept",
        file=sys.stderr,
    )


def transform_error(estimated: F64, truth: F64) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) between two transforms."""
    d = transforms.invert(truth) @ estimated
    return transforms.rotation_angle_deg(d[:3, :3]), float(
        np.linalg.norm(estimated[:3, 3] - truth[:3, 3])
    )

"""Where the fused wrist error in fast motion comes from (docs/fusion.md, "Fast motion").

Runs the real-motion clips through the fuser with ``[fusion]`` overrides given as JSON and
prints the wrist error by true speed band, for the fused skeleton, for the fused chain
placed on the true pelvis (is the root the cause?) and for each camera alone (its latest
report held):

    python tools/fast_motion_breakdown.py '{"max_angle_rate_rad_s": 1000}' mediapipe_3d
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from skelfuse.bench import accuracy
from skelfuse.bench import motion as bands
from skelfuse.fusion.fuser import CameraModel, Fuser
from skelfuse.fusion.params import IMPROVED
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.skeleton import Joint

WRISTS = [Joint.LEFT_WRIST, Joint.RIGHT_WRIST]
CHAIN = 11  # pelvis .. the hips: the joints the fused skeleton has


def main(overrides: dict[str, Any], tracker: str) -> None:
    params = replace(IMPROVED, **overrides)
    cell = SimCell(cameras=tuple(default_cameras(2)))
    cams = [CameraModel(c.name, c.to_world) for c in cell.cameras]
    by_name = {c.name: c for c in cams}
    sums: dict[tuple[str, str], list[float]] = {}
    clips = sorted(accuracy.DEFAULT_MOCAP.glob("*.bvh"))
    for k, clip in enumerate(clips, 1):
        sys.stderr.write(f"[breakdown] {k}/{len(clips)} {clip.stem}\n")
        motion = accuracy._motion(accuracy.Job("bvh", clip.stem, path=str(clip)), 0)
        run = simulate(motion, cell, [tracker], ["improved"], seed=0)[(tracker, "improved")]
        fuser = Fuser(cams, params)
        n = len(run.observations)
        fused = np.full((n, CHAIN, 3), np.nan)
        held = {c.name: np.full((n, CHAIN, 3), np.nan) for c in cams}
        last = {c.name: np.full((CHAIN, 3), np.nan) for c in cams}
        for i, obs in enumerate(run.observations):
            frame = fuser.push(obs)
            if frame.valid:
                fused[i] = frame.joints[:CHAIN]
            seen = accuracy._world(by_name[obs.camera], obs.joints)[:CHAIN]
            ok = np.isfinite(seen).all(axis=1)
            last[obs.camera][ok] = seen[ok]
            for name, est in held.items():
                est[i] = last[name]
        truth = np.array(run.truth)[:, :CHAIN]
        times = np.array([o.t for o in run.observations])
        speed = bands.true_speed(times, [o.camera for o in run.observations], truth)[:, WRISTS]
        on_true_root = fused - fused[:, [Joint.PELVIS]] + truth[:, [Joint.PELVIS]]
        estimates = {"fused": fused, "fused on the true pelvis": on_true_root, **held}
        for name, est in estimates.items():
            err = np.linalg.norm(est[:, WRISTS] - truth[:, WRISTS], axis=2)
            for band in bands.BANDS:
                sel = (speed >= band[0]) & (speed < band[1]) & np.isfinite(err)
                acc = sums.setdefault((name, bands.band_label(band)), [0.0, 0.0])
                acc[0] += float(err[sel].sum())
                acc[1] += float(sel.sum())
    print(f"{tracker}, improved with {overrides or 'no overrides'}: wrist error (cm)")
    for (name, label), (total, count) in sums.items():
        print(f"  {name:26s} {label:12s} {100.0 * total / max(count, 1.0):6.1f}  n={count:.0f}")


if __name__ == "__main__":
    main(
        json.loads(sys.argv[1]) if len(sys.argv) > 1 else {},
        sys.argv[2] if len(sys.argv) > 2 else "mediapipe_3d",
    )

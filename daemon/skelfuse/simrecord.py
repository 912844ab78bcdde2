"""``skelfuse sim``: write a simulated recording (observations, truth, matching config)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from skelfuse.config import MAX_SIM_PEOPLE
from skelfuse.errors import FatalError
from skelfuse.observation import observation_to_json
from skelfuse.sim import tasks
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.sim.config import render
from skelfuse.skeleton import Joint


def motion_for(task: str, touches: int, seed: int) -> tasks.Motion:
    """The motion a task name stands for: ``static``, ``dynamic`` or a BVH file path."""
    if task == "static":
        return tasks.static_task(touches, seed=seed)
    if task == "dynamic":
        return tasks.dynamic_task(2, 1, seed=seed)
    path = Path(task)
    if path.suffix.lower() != ".bvh":
        raise FatalError(f"--task: expected 'static', 'dynamic' or a .bvh file, got {task!r}")
    return tasks.bvh_task(path, seed=seed)


def record(
    out: Path,
    task: str,
    tracker: str,
    lifting: str,
    touches: int,
    seed: int,
    cameras: int,
    truth: Path | None,
    config: Path | None,
    people: int = 1,
) -> None:
    """Simulate and write the observations in arrival order (the order fusion consumes);
    ``people`` > 1: passers-by behind the task's person, people-form lines."""
    try:
        cams = default_cameras(cameras)
    except ValueError as e:
        raise FatalError(f"--cameras: {e}") from None
    if not 1 <= people <= MAX_SIM_PEOPLE:
        raise FatalError(f"--people: expected 1..{MAX_SIM_PEOPLE}, got {people}")
    cell = SimCell(cameras=tuple(cams))
    motion = motion_for(task, touches, seed)
    others = [tasks.passer_by(k, motion.times.size, seed) for k in range(1, people)]

    def progress(f: float) -> None:
        sys.stderr.write(f"\rsimulating {motion.name}: {100 * f:5.1f} %")
        sys.stderr.flush()

    runs = simulate(motion, cell, [tracker], [lifting], seed, progress, others)
    sys.stderr.write("\n")
    run = runs[(tracker, lifting)]
    with out.open("w") as f:
        for obs in run.observations:
            f.write(observation_to_json(obs) + "\n")
    if truth is not None:
        with truth.open("w") as f:
            everyone = run.people_truth or [()] * len(run.observations)
            rows = zip(run.observations, run.truth, run.sample, everyone, strict=True)
            for obs, joints, sample, all_truth in rows:
                row: dict[str, object] = {
                    "t": round(obs.t, 6),
                    "camera": obs.camera,
                    "joints": _joints(joints),
                    "target": None
                    if motion.test_wrist[sample] < 0
                    else [round(float(x), 6) for x in motion.target[sample]],
                    "test_wrist": None
                    if motion.test_wrist[sample] < 0
                    else Joint(int(motion.test_wrist[sample])).key,
                    "evaluate": bool(motion.evaluate[sample]),
                }
                if all_truth:
                    row["people"] = [
                        {"id": k, "joints": _joints(person)} for k, person in enumerate(all_truth)
                    ]
                f.write(json.dumps(row, separators=(",", ":")) + "\n")
    if config is not None:
        config.write_text(render(cams, people=people))
    print(f"wrote {len(run.observations)} observations to {out}", file=sys.stderr)


def _joints(joints: NDArray[np.float64]) -> dict[str, list[float]]:
    return {j.key: [round(float(x), 6) for x in joints[j]] for j in Joint}

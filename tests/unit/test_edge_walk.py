"""Issue "fast motion", point 4: a person walking across the edges of both views (partly
out of frame, joints at the image border, depth from the background or the robot) never
yields a fused skeleton far from where they are, and the safety chain never says CLEAR
while they stand in a protective zone at the edge."""

import numpy as np
import pytest

from skelfuse.bench import safety as bench
from skelfuse.fusion.fuser import Fuser
from skelfuse.fusion.params import IMPROVED
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.sim.tracker import TRACKERS


@pytest.mark.parametrize("seed", [1])  # seed 0: the safety benchmark's edge walk
def test_no_valid_fused_joint_is_far_from_the_person_at_the_edges(seed):
    """Every joint the fused frame vouches for within 0.5 m of the truth, and every joint
    beyond a link extrapolated too long within 0.5 m of the ball it is bounded by (the
    arm's length round its anchor), for every tracker mode."""
    motion = bench.edge_walk(np.random.default_rng(seed), 1)
    cams = bench._cell_config(False).camera_models()
    runs = simulate(
        motion, SimCell(cameras=tuple(default_cameras(2))), list(TRACKERS), ["improved"], seed=seed
    )
    for (tracker, _), run in runs.items():
        fuser = Fuser(cams, IMPROVED)
        worst, valid = 0.0, 0
        for obs, truth in zip(run.observations, run.truth, strict=True):
            frame = fuser.push(obs)
            if frame.valid:
                valid += 1
                worst = max(worst, bench.unreported_error_m(frame, truth))
        assert valid > 0.1 * len(run.observations), tracker  # placed while seen, not given up
        assert worst <= bench.FAR_M, (tracker, worst)


@pytest.mark.parametrize("seed", [1])  # seed 0: in the safety benchmark's quick test
def test_the_safety_chain_has_no_false_clear_at_the_edges(seed):
    scenario = next(s for s in bench.scenarios(seed, 1) if s.name == "edge_walk")
    r = bench.run_scenario(scenario, seed)
    assert r["entries"] >= 6  # into the edge zones, at 1.75 m and 2.4 m, each way
    assert r["false_clear"] == 0
    assert r["far_joint_frames"] == 0, r["worst_joint_error_m"]
    assert r["fused_frames_late"]
    assert max(r["fused_frames_late"]) == 0  # STOP (or UNKNOWN) in the entry frame

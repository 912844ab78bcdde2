"""One safety chain: the daemon (in-process, on an injected clock), ``skelfuse fuse`` and
``skelfuse bench safety`` judge one recording identically, observation by observation."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from skelfuse.bench import safety as bench
from skelfuse.bench.latency import free_port
from skelfuse.config import ZenohConfig
from skelfuse.observation import Observation, observation_to_json, read_observations
from skelfuse.offline import fuse_stream
from skelfuse.service import Daemon
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.skeleton import Joint


class Clock:
    """An injected clock: seconds set by the test, never the machine's."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _recording(tmp_path: Path) -> Path:
    """The bench's walk-in scenario as a recording, with one camera frame whose wrist is
    100 m away (refused by every pipeline alike)."""
    sc = bench.scenarios(seed=3, scale=1)[0]
    cell = SimCell(cameras=tuple(default_cameras(2)))
    run = simulate(sc.motion, cell, ["mediapipe_2d"], ["improved"], seed=3)[
        ("mediapipe_2d", "improved")
    ]
    observations = sorted(run.observations, key=lambda o: o.t)
    k = len(observations) // 3
    wild = observations[k].joints.copy()
    wild[Joint.RIGHT_WRIST] = [0.0, 0.0, 100.0]
    observations[k] = replace(observations[k], joints=wild)
    path = tmp_path / "walk_in.jsonl"
    path.write_text("".join(observation_to_json(o) + "\n" for o in observations))
    return path


def test_daemon_offline_and_bench_give_identical_verdicts(tmp_path: Path):
    rec = _recording(tmp_path)
    cfg = bench._cell_config(separation=False)
    cfg = replace(cfg, zenoh=ZenohConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)))

    # skelfuse fuse
    out = io.StringIO()
    with rec.open() as f:
        fuse_stream(cfg, f, out, str(rec))
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    offline = [line["zones"] for line in lines if not line.get("heartbeat")]
    refused = [line for line in lines if "refused" in line]
    assert len(refused) == 1
    assert "joints.right_wrist" in refused[0]["refused"]

    # skelfuse bench safety's loop
    with rec.open() as f:
        observations: list[Observation] = list(read_observations(f, str(rec)))
    rows = bench.chain_reports(cfg, [(o.t, o) for o in observations])
    bench_reports = [r.to_dict() for _, _, fused, r in rows if fused]
    bench_all = [r.to_dict() for _, _, _, r in rows]

    # the daemon, in-process, the injected clock at each observation's capture time
    clock = Clock()
    daemon = Daemon(cfg, status_out=io.StringIO(), clock=clock, wall=clock)
    daemon_reports = []
    try:
        for obs in observations:
            clock.t = obs.t
            daemon.handle_arrivals([(obs.t, obs)])
            assert daemon._verdict is not None
            daemon_reports.append(daemon._verdict.report.to_dict())
    finally:
        daemon._shutdown()

    def strip(zones: dict) -> dict:
        return {k: v for k, v in zones.items() if k not in ("seq", "t")}

    assert len(offline) == len(bench_reports) == len(daemon_reports) == len(observations)
    assert [strip(z) for z in offline] == bench_reports == daemon_reports
    # the heartbeats (offline and bench alike) in gaps of the recording
    all_offline = [strip(line["zones"]) for line in lines]
    assert all_offline == bench_all
    states = {r["state"] for r in daemon_reports}
    assert {"stop", "clear"} <= states  # the person walks into the protective zone and out
    assert (
        daemon.chain.refused[
            ("camera " + observations[len(observations) // 3].camera, "out-of-bounds")
        ]
        == 1
    )
    assert np.isfinite([o.t for o in observations]).all()

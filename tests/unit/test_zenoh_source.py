"""The zenoh source: its clock check (NTP-style offset from round trips) and what follows."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from skelfuse.bench.latency import free_port
from skelfuse.config import parse_config
from skelfuse.observation import Observation, observation_to_json
from skelfuse.skeleton import N_JOINTS
from skelfuse.sources.zenoh_source import ZenohSource, clock_offset

EYE = np.eye(4).tolist()


def test_clock_offset_takes_the_shortest_round_trip():
    # (sent, node time, back): the node's clock runs 5 ms ahead; queueing delays one reply
    samples = [(10.0, 10.0060, 10.002), (11.0, 11.0300, 11.040), (12.0, 12.0055, 12.001)]
    offset, rtt = clock_offset(samples)
    assert offset == pytest.approx(0.005, abs=1e-9)
    assert rtt == pytest.approx(0.001)


def _peer(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def test_a_node_with_a_wrong_clock_has_its_cameras_counted_stale():
    """Real Zenoh sessions on loopback: a node 500 ms ahead, then corrected."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = parse_config(
        {"cell": {"name": "c"}, "cameras": [{"name": "left", "source": "zenoh", "to_world": EYE}]},
        "test",
    )
    skew = {"s": 0.5}
    node = _peer(listen=endpoint)
    fusion = _peer(connect=endpoint)
    q = node.declare_queryable(
        "skelfuse/c/node/box1/clock",
        lambda query: query.reply("skelfuse/c/node/box1/clock",
                                  json.dumps({"t": time.time() + skew["s"]})),
    )  # fmt: skip
    src = ZenohSource(cfg, fusion, threading.Event())
    src.start()
    try:
        time.sleep(0.5)  # the sessions meet
        obs = Observation(time.time(), "left", np.full((N_JOINTS, 3), 0.5))
        node.put("skelfuse/c/camera/left/observation", observation_to_json(obs),
                 attachment=b"box1")  # fmt: skip
        deadline = time.monotonic() + 5
        while not src.queues["left"].size() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.queues["left"].size() == 1
        src.poll_clocks()
        nodes = src.describe()["nodes"]
        assert nodes["box1"]["clock_offset_ms"] == pytest.approx(500.0, abs=60.0)
        assert nodes["box1"]["clock_ok"] is False
        assert src.link_states() == {"left": "stale"}  # its frames cannot be aged: fail-safe
        skew["s"] = 0.0
        for _ in range(9):  # the bad samples age out of the window of 8
            src.poll_clocks()
        assert src.describe()["nodes"]["box1"]["clock_ok"] is True
        assert src.link_states() == {}
    finally:
        src.stop()
        q.undeclare()
        fusion.close()
        node.close()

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
from skelfuse.sources.zenoh_source import WriterCheck, ZenohSource, clock_offset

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
        lambda query: query.reply(
            "skelfuse/c/node/box1/clock", json.dumps({"t": time.time() + skew["s"]})
        ),
    )
    src = ZenohSource(cfg, fusion, threading.Event())
    src.start()
    try:
        time.sleep(0.5)  # the sessions meet
        obs = Observation(time.time(), "left", np.full((N_JOINTS, 3), 0.5), seq=0)
        node.put("skelfuse/c/camera/left/observation", observation_to_json(obs), attachment=b"box1")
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


def test_one_writer_in_order_with_losses_and_a_restart_after_a_gap_is_taken():
    w = WriterCheck(window_s=0.1, node="box1")
    times = [10.0 + seq / 30 for seq in range(5)]
    assert [w.check(seq, t, "box1", t) for seq, t in enumerate(times)] == [None] * 5
    assert w.check(9, 10.4, "box1", 10.4) is None  # frames lost on the way: a gap in seq
    assert w.check(0, 10.7, "box1", 10.7) is None  # restart: quiet for the window, seq from 0
    assert w.check(1, 10.72, "box1", 10.72) is None
    assert w.check(2, 10.74, "box2", 10.74) == "wrong node"  # refused, the stream untouched
    assert w.check(2, 10.75, "box1", 10.75) is None
    assert not w.doubted(10.75)


def test_two_writers_interleaved_are_doubted_until_one_is_quiet_for_the_window():
    w = WriterCheck(window_s=0.1)
    real = [(k, 100.0 + k / 30) for k in range(6)]
    assert w.check(*real[0], "box1", real[0][1]) is None
    # an impostor with the node's name, its own count, three frames to every real one
    verdicts = []
    for k in range(1, 6):
        seq, t = real[k]
        for j in range(3):
            fake_t = t - 0.01 + j * 0.003
            verdicts.append(w.check(k * 3 + j, fake_t + 0.02, "box1", fake_t))
        verdicts.append(w.check(seq, t, "box1", t))
    # the impostor's first burst runs ahead of the real stream, as one writer's would, until
    # the next real frame goes back: from then on every frame, real or not, is refused
    assert verdicts[:4] == [None, None, None, "two writers"]
    assert set(verdicts[4:]) == {"two writers"}
    assert w.doubted(real[5][1] + 0.05)
    # the impostor stops: the real stream alone clears the doubt one window later
    t = real[5][1]
    later = [w.check(6 + k, t + (k + 1) / 30, "box1", t + (k + 1) / 30) for k in range(8)]
    assert later[0] == "two writers"  # goes back from the impostor's last frame
    assert later[-1] is None
    # two attachments at once, even in order, are two writers too
    w2 = WriterCheck(window_s=0.1)
    assert w2.check(0, 1.0, "box1", 1.0) is None
    assert w2.check(1, 1.03, "box9", 1.03) == "two writers"

"""Camera frames bound to their node: an impostor on a camera's key, with TLS and without.

The real camera node publishes the simulated cell (the worker alone: single-form lines),
where the person stands in a protective zone (STOP). The impostor copies every real frame
of ``left`` three times, 3 m further away (outside the zone), stamped newer, numbered on
from the real ``seq`` and carrying the node's name: if any copy were fused the zone could
clear. Real processes, real Zenoh on
loopback, real certificates from ``skelfuse keys init``.
"""

from __future__ import annotations

import json
import queue
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import zenoh
from daemon_process import Daemon, camera_node, one_person_config

from skelfuse import keys
from skelfuse.bench.latency import free_port
from skelfuse.observation import observation_to_json, parse_observation
from skelfuse.safety.states import SafetyState as S

ZONE = """
[safety]
hold_ms = 300

[[zones]]
name = "table"
level = "protective"
shape = "box"
min = [-2.0, 0.3, 0.0]
max = [2.0, 2.0, 2.2]
"""
MARK = 0.777
"""The impostor's frames carry this depth step: a recording shows whether one was taken."""


class Impostor:
    """Copies ``left``'s real frames 3x, moved out of the zone, on the same key (from its own
    thread: a put inside a subscriber's callback can stall the session)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.sent = 0
        self.on = threading.Event()
        self._stop = threading.Event()
        self._real: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._sub = session.declare_subscriber(
            "skelfuse/sim/camera/left/observation",
            lambda s: self._real.put(s.payload.to_bytes()) if self.on.is_set() else None,
        )
        self._thread = threading.Thread(target=self._copy, daemon=True)
        self._thread.start()

    def _copy(self) -> None:
        while not self._stop.is_set():
            try:
                real = parse_observation(self._real.get(timeout=0.1), "impostor", 1)
            except queue.Empty:
                continue
            if real.depth_step == MARK:
                continue  # its own copy (a session hears its own puts)
            assert real.seq is not None
            moved = real.joints.copy()
            moved[:, 2] += 3.0  # 3 m further from the camera: out of the zone
            for j in range(3):
                fake = replace(
                    real,
                    t=real.t + 0.001 * (j + 1),
                    joints=moved,
                    seq=real.seq + 1 + j,
                    depth_step=MARK,
                )
                self.session.put(
                    "skelfuse/sim/camera/left/observation",
                    observation_to_json(fake),
                    attachment=b"box1",
                )
                self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sub.undeclare()


def _status(session: zenoh.Session, d: Daemon) -> dict[str, Any]:
    sub = session.declare_subscriber("skelfuse/sim/status", zenoh.handlers.FifoChannel(100))
    try:
        for _ in range(40):
            d.pump(0.1)
            s = sub.try_recv()
            if s is not None:
                return dict(json.loads(s.payload.to_string()))
    finally:
        sub.undeclare()
    raise AssertionError("no status within 4 s")


def _cells(tmp_path: Path, zenoh_fusion: str = "", zenoh_node: str = "") -> tuple[Path, Path]:
    fusion = tmp_path / "fusion.toml"
    remote = one_person_config().replace('source = "sim"', 'source = "zenoh"\nnode = "box1"')
    fusion.write_text(remote + ZONE + zenoh_fusion)
    node = tmp_path / "node.toml"
    node.write_text(one_person_config() + '\n[daemon]\nnode = "box1"\n' + zenoh_node)
    return fusion, node


def test_with_tls_an_impostor_without_the_nodes_certificate_changes_nothing(tmp_path: Path):
    port = free_port()
    out = tmp_path / "keys"
    keys.init(
        "sim",
        out,
        listen=f"tls/127.0.0.1:{port}",
        nodes={"box1": ["left", "right"], "box2": ["far"]},
    )
    fusion_cfg, node_cfg = _cells(tmp_path)
    record = tmp_path / "taken.jsonl"
    d = Daemon(
        tmp_path,
        "--zenoh-config",
        str(out / "fusion.json5"),
        "--record",
        str(record),
        config=fusion_cfg,
    )
    node = camera_node(node_cfg, "--zenoh-config", str(out / "box1.json5"))
    # another node of the cell: a certificate, but not for left's key
    session = zenoh.open(zenoh.Config.from_file(str(out / "box2.json5")))
    impostor = Impostor(session)
    try:
        assert d.pump_until(lambda: any(t.state is S.STOP for t in d.telegrams), 30)
        impostor.on.set()
        mark = len(d.telegrams)
        d.pump(4.0)
        status = _status(session, d)
    finally:
        impostor.close()
        session.close()
        node.terminate()
        node.communicate(timeout=10)
        code, _ = d.stop()
    assert code == 0
    assert impostor.sent > 100
    during = d.telegrams[mark:]
    assert len(during) > 60
    # the real frames' verdict: STOP (UNKNOWN where this loaded machine delivers a frame
    # late, as without the impostor), never the CLEAR its frames would give
    assert S.CLEAR not in {t.state for t in during}
    assert sum(t.state is S.STOP for t in during) > 0.5 * len(during)
    zs = status["source"]["zenoh"]
    assert zs["rejected"] == {"left": 0, "right": 0}  # the router never delivered one
    assert zs["two_writers"] == []
    taken = [json.loads(line) for line in record.read_text().splitlines()]
    assert len(taken) > 100
    assert not [o for o in taken if o.get("depth_step") == MARK]


def test_without_tls_an_impostor_with_the_nodes_name_makes_the_camera_stale(tmp_path: Path):
    fusion_port, node_port = free_port(), free_port()
    fusion_cfg, node_cfg = _cells(
        tmp_path,
        f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{fusion_port}"]\n'
        f'connect = ["tcp/127.0.0.1:{node_port}"]\n',
        f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{node_port}"]\n',
    )
    record = tmp_path / "taken.jsonl"
    node = camera_node(node_cfg)
    d = Daemon(tmp_path, "--record", str(record), config=fusion_cfg)
    conf = zenoh.Config()  # a peer on the factory network: it reaches both boxes
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5(
        "connect/endpoints", json.dumps([f"tcp/127.0.0.1:{p}" for p in (fusion_port, node_port)])
    )
    session = zenoh.open(conf)
    impostor = Impostor(session)
    try:
        assert d.pump_until(lambda: any(t.state is S.STOP for t in d.telegrams), 30)
        impostor.on.set()
        mark = len(d.telegrams)
        assert d.pump_until(lambda: any(t.state is S.UNKNOWN for t in d.telegrams[mark:]), 5)
        d.pump(2.0)
        status = _status(session, d)
        impostor.on.clear()  # the impostor stops: the real stream alone again
        after = len(d.telegrams)
        for _ in range(10):  # statuses until left streams again (a loaded machine may lag)
            status_after = _status(session, d)
            if status_after["cameras"]["left"]["state"] == "streaming":
                break
        back = len(d.telegrams)
        assert d.pump_until(lambda: any(t.state is S.STOP for t in d.telegrams[back:]), 10)
    finally:
        impostor.close()
        session.close()
        node.terminate()
        node.communicate(timeout=10)
        code, _ = d.stop()
    assert code == 0
    during = d.telegrams[mark:after]
    assert S.CLEAR not in {t.state for t in during}
    first = next(k for k, t in enumerate(during) if t.state is S.UNKNOWN)
    assert {t.state for t in during[first:]} == {S.UNKNOWN}  # until the impostor stops
    assert status["state"] == "unknown"
    assert status["reason"] == "camera left: two writers"
    assert status["cameras"]["left"]["state"] == "stale"
    assert status["cameras"]["left"]["doubt"] == "two writers"
    assert status["source"]["zenoh"]["refused_by"]["left"]["two writers"] > 30
    assert status_after["source"]["zenoh"]["two_writers"] == []
    assert status_after["cameras"]["left"]["state"] == "streaming"
    assert "doubt" not in status_after["cameras"]["left"]
    assert "frames from two writers" in d.stderr
    # at most the impostor's first burst was taken (before the next real frame betrayed it)
    taken = [json.loads(line) for line in record.read_text().splitlines()]
    assert len([o for o in taken if o.get("depth_step") == MARK]) <= 3

"""`skelfuse view` as a real process: a real Foxglove WebSocket client (`websockets`,
subprotocol foxglove.sdk.v1) against the view of a real daemon on the simulated cell (its
telegram read by the view's serial tap, its MCAP recording read back), and the view on a
network where a hostile peer sends junk: it publishes nothing, leaves the junk out, keeps
serving, and greys every zone when it is no longer told their states."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import websockets
import zenoh
from daemon_process import ROOT, Daemon, processes_matching, validate_all, zenoh_peer
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader

from skelfuse.bench.latency import free_port
from skelfuse.view.scene import STATE_COLOURS

ZONES_EXAMPLE = ROOT / "config" / "zones-example.toml"
SCHEMAS = ROOT / "daemon" / "skelfuse" / "schemas"
TOPICS = {
    "/skelfuse/scene",
    "/tf",
    "/skelfuse/cameras/left",
    "/skelfuse/cameras/right",
    "/skelfuse/status",
    "/skelfuse/zones",
}
Messages = dict[str, list[tuple[int, bytes]]]


def _cell(tmp: Path) -> tuple[Path, int]:
    port = free_port()
    cfg = tmp / "cell.toml"
    cfg.write_text(ZONES_EXAMPLE.read_text() + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    return cfg, port


class View:
    """``skelfuse view --port 0`` as a child process; its URL from its first line."""

    def __init__(self, cfg: Path, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skelfuse", "view", "--config", str(cfg), "--port", "0", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()
        found = re.search(r"ws://[0-9.]+:\d+", first)
        assert found, first + (self.proc.stderr.read() if self.proc.stderr else "")
        self.url = found.group(0)

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=20)
        return self.proc.returncode, err


def _colour(e: Any) -> tuple[float, ...]:
    prim = (list(e.cubes) or list(e.cylinders) or list(e.triangles))[0]
    return (prim.color.r, prim.color.g, prim.color.b, prim.color.a)


def _zone_state(e: Any) -> str:
    """The state a zone entity is drawn in, by its colour; checked against its text."""
    (state,) = [s for s, rgba in STATE_COLOURS.items() if np.allclose(_colour(e), rgba)]
    assert state in e.texts[0].text, e.texts[0].text
    return state


async def _session(
    url: str, seconds: float, done: Any = None
) -> tuple[dict[str, Any], dict[str, dict[str, Any]], Messages]:
    """Connect, read the server's info and channels, subscribe to every channel and
    collect messages for ``seconds`` (or until ``done(messages)``)."""
    info: dict[str, Any] = {}
    channels: dict[str, dict[str, Any]] = {}
    got: Messages = defaultdict(list)
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        end = time.monotonic() + seconds
        subscribed = False
        by_sub: dict[int, str] = {}
        while time.monotonic() < end:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
                if not subscribed and set(channels) >= TOPICS:
                    subs = [
                        {"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())
                    ]
                    by_sub = {s["id"]: t for s, t in zip(subs, channels, strict=True)}
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    subscribed = True
            elif raw[0] == 1:  # message data: opcode, u32 subscription, u64 log time, payload
                sub, log_time = struct.unpack_from("<IQ", raw, 1)
                got[by_sub[sub]].append((log_time, raw[13:]))
                if done is not None and done(got):
                    break
    return info, channels, got


def _scenes(got: Messages) -> list[SceneUpdate]:
    out = []
    for _, data in got["/skelfuse/scene"]:
        u = SceneUpdate()
        u.ParseFromString(data)
        out.append(u)
    return out


def _told(got: Messages) -> list[str]:
    """The states the robot zone was drawn in from a zones message (not greyed)."""
    return [
        _zone_state(e)
        for u in _scenes(got)
        for e in u.entities
        if e.id == "zone/robot" and "no data" not in e.texts[0].text
    ]


def _is_person(e: Any) -> bool:
    """A person's own entity (``person/<id>``, not its ``person/<id>/radius``)."""
    return re.fullmatch(r"person/\d+", e.id) is not None


def _check_person(e: Any) -> int:
    """A person entity: a line list whose every point is one of its joints' spheres;
    returns its number of line segments (links)."""
    points = [(p.x, p.y, p.z) for p in e.lines[0].points]
    joints = {(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in e.spheres}
    assert len(points) % 2 == 0
    assert set(points) <= joints
    assert len(joints) <= 11
    return len(points) // 2


def test_a_foxglove_client_sees_the_simulated_cell_live_and_in_the_recording(tmp_path: Path):
    cfg, _ = _cell(tmp_path)
    daemon = Daemon(tmp_path, config=cfg, read_pty=False)
    record = tmp_path / "live.mcap"
    view = View(cfg, "--record", str(record), "--plc", daemon.pty)

    def enough(got: Messages) -> bool:
        scenes = _scenes(got) if len(got["/skelfuse/scene"]) % 10 == 0 else []
        full = any(
            _is_person(e) and len(e.lines[0].points) == 16 for u in scenes for e in u.entities
        )
        return full and bool(got["/skelfuse/telegram"]) and len(got["/skelfuse/scene"]) > 60

    try:
        info, channels, got = asyncio.run(_session(view.url, 60.0, enough))
        time.sleep(0.5)
    finally:
        code, err = view.stop()
        daemon_code, _ = daemon.stop()
    assert code == 0, err
    assert daemon_code == 0
    # only reading: no client publishing, parameters or services
    assert info["capabilities"] == []
    assert set(channels) == TOPICS | {"/skelfuse/telegram"}
    for topic in ("/skelfuse/scene", "/skelfuse/cameras/left", "/skelfuse/cameras/right"):
        assert channels[topic]["encoding"] == "protobuf"
        assert channels[topic]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    for topic, name, file in (
        ("/skelfuse/status", "skelfuse.status/1", "status"),
        ("/skelfuse/zones", "skelfuse.zones/2", "zones"),
        ("/skelfuse/telegram", "skelfuse.telegram-view/1", "telegram"),
    ):
        c = channels[topic]
        assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("json", name, "jsonschema")
        assert json.loads(c["schema"]) == json.loads((SCHEMAS / f"{file}.json").read_text())

    scenes = _scenes(got)
    segments, states, radii = [], set(), []
    for u in scenes:
        for e in u.entities:
            if _is_person(e):
                assert e.frame_id == "world"
                segments.append(_check_person(e))
            elif e.id.startswith("person/"):  # its radii: one faint sphere per joint
                assert e.id.endswith("/radius")
                radii.append(len(e.spheres))
            elif e.id.startswith("zone/"):
                states.add(_zone_state(e))
    assert max(segments) == 8  # every link of a fully seen person
    assert radii
    assert max(radii) == 11
    assert states & {"clear", "warn", "stop"}  # the daemon's states reach the picture
    last = {e.id: e for e in scenes[-1].entities}
    assert {"zone/robot", "zone/approach", "robot", "camera/left", "camera/right"} <= set(last)
    assert len(last["robot"].cylinders) == 2
    assert last["camera/left"].frame_id == "camera/left"
    tf = FrameTransforms()
    tf.ParseFromString(got["/tf"][0][1])
    assert {t.child_frame_id for t in tf.transforms} == {"camera/left", "camera/right"}
    assert got["/skelfuse/cameras/left"]
    assert got["/skelfuse/cameras/right"]
    zones_schema = json.loads((SCHEMAS / "zones.json").read_text())
    validate_all((json.loads(d) for _, d in got["/skelfuse/zones"][:50]), zones_schema)  # as sent
    telegram_schema = json.loads((SCHEMAS / "telegram.json").read_text())
    validate_all((json.loads(d) for _, d in got["/skelfuse/telegram"]), telegram_schema)

    # the recording holds what was served
    with record.open("rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}  # type: ignore[union-attr]
        recorded = sum(1 for _, c, _ in reader.iter_messages(topics=["/skelfuse/scene"]))
    assert TOPICS | {"/skelfuse/telegram"} == topics
    assert recorded >= len(scenes)


JUNK: list[tuple[str, bytes]] = [
    ("skeleton", b"not json"),
    ("skeleton", b"[1, 2]"),
    ("skeleton", b'{"persons": "everyone"}'),
    ("skeleton", b'{"persons": [{"id": 1, "valid": true, "joints": {"pelvis": ["a", 0, 0]}}]}'),
    ("skeleton", b'{"persons": [' + b"[" * 5000 + b"]" * 5000 + b"]}"),
    ("skeleton", b'{"persons": []}' + b" " * (2 * 1024 * 1024)),
    ("zones", b'{"t": "soon", "zones": []}'),
    ("zones", b"\xff\xfe\x00"),
    (  # every zone clear, an hour ahead
        "zones",
        json.dumps(
            {
                "seq": 1,
                "t": time.time() + 3600,
                "zone_set": "production",
                "state": "clear",
                "zones": [
                    {"name": "robot", "state": "clear", "distance_m": 2.0, "persons": []},
                    {"name": "approach", "state": "clear", "distance_m": 2.0, "persons": []},
                ],
            }
        ).encode(),
    ),
    ("status", b"{{{{"),
    ("camera/left/observation", b'{"t": 1, "camera": "right", "joints": {}}'),
    ("camera/left/observation", b'{"t": 1, "camera": "left", "joints": {"pelvis": [1, 2]}}'),
    ("robot/state", b'{"t": 1, "points": [[0, 0, 0]], "radii": [5]}'),
]


def test_the_view_publishes_nothing_leaves_junk_out_and_greys_what_it_is_not_told(
    tmp_path: Path,
):
    cfg, port = _cell(tmp_path)
    put: list[tuple[str, bytes]] = []
    seen: list[tuple[str, bytes]] = []
    with zenoh_peer(port, listen=True) as peer:
        sub = peer.declare_subscriber("**", zenoh.handlers.FifoChannel(100_000))
        view = View(cfg)

        def send(key: str, payload: bytes) -> None:
            full = f"skelfuse/sim/{key}"
            # blocking: Zenoh's default drops a sample its queue has no room for, and three
            # 2 MiB samples in a row lost one now and then (the count below then fails)
            peer.put(full, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            put.append((full, payload))

        stop_zones = {
            "seq": 0,
            "t": time.time(),
            "zone_set": "production",
            "state": "stop",
            "zones": [
                {"name": "robot", "state": "stop", "distance_m": 0.0, "persons": []},
                {"name": "approach", "state": "clear", "distance_m": 1.0, "persons": []},
            ],
        }

        async def keep_telling() -> None:
            while True:  # until the view has drawn it (a slow start may miss the first)
                send("zones", json.dumps({**stop_zones, "t": time.time()}).encode())
                await asyncio.sleep(0.25)

        async def drive() -> tuple[Messages, Messages]:
            telling = asyncio.create_task(keep_telling())
            _, _, first = await _session(view.url, 30.0, done=lambda got: "stop" in _told(got))
            telling.cancel()
            await asyncio.sleep(1.5)  # no zones message for over a second from here on
            for key, payload in JUNK * 3:  # junk only from now on: no valid zones message
                send(key, payload)
            _, _, later = await _session(view.url, 3.0)
            return first, later

        try:
            first, later = asyncio.run(drive())
            alive = view.proc.poll() is None
        finally:
            code, err = view.stop()
        while (s := sub.try_recv()) is not None:
            seen.append((str(s.key_expr), s.payload.to_bytes()))
        sub.undeclare()
    assert alive
    assert code == 0, err
    # every sample on the cell's network is one this test put: the view published nothing
    assert seen
    assert set(seen) <= set(put)
    # the valid zones message was drawn as told ...
    assert "stop" in _told(first)
    # ... and once no zones message came for a second, every zone is grey with the reason
    greyed = [e for u in _scenes(later) for e in u.entities if e.id.startswith("zone/")]
    assert greyed
    assert all(_zone_state(e) == "unknown" for e in greyed)
    assert all("no data" in e.texts[0].text for e in greyed)
    assert not any(e.id.startswith("person/") for u in _scenes(later) for e in u.entities)
    # each kind of junk was named on standard error, and the view kept its count
    for key in ("skeleton", "zones", "status", "camera/left/observation"):
        assert f"skelfuse/sim/{key}: message left out" in err, key
    summary = re.search(r"(\d+) messages received, (\d+) left out", err)
    assert summary
    # every junk message left out (the one from the future too), but the skeleton whose only
    # fault is a bad joint (that joint is left out of the picture, not the message) and the
    # robot state (this cell's robot is static: robot/state is not read at all)
    assert int(summary.group(2)) == (len(JUNK) - 2) * 3
    assert "robot/state" not in err


def test_make_run_view_starts_the_simulated_cell_and_its_view(tmp_path: Path):
    """What a new user runs: the daemon and the view together; the view shows the people
    and the zones as the daemon judges them; Ctrl-C (SIGINT to the group) stops both."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAKE")}
    proc = subprocess.Popen(
        ["make", "--no-print-directory", "run-view", "VIEW_ARGS=--port 0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
        start_new_session=True,
    )
    assert proc.stdout is not None
    url = ""
    deadline = time.monotonic() + 120
    while not url and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        found = re.search(r"skelfuse view: cell 'sim' on (ws://[0-9.]+:\d+)", line)
        url = found.group(1) if found else ""
    try:
        assert url, "make run-view printed no view address"

        def told(got: Messages) -> bool:
            return any(
                e.id.startswith("person/") and _zone_states_told(u)
                for u in _scenes(got)[-5:]
                for e in u.entities
            )

        _, channels, got = asyncio.run(_session(url, 60.0, told))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.communicate(timeout=30)
        code = proc.returncode
    assert set(channels) == TOPICS
    assert told(got)
    assert code in (0, 2, 130, -signal.SIGINT)  # make reports the interrupt (or dies of it)
    assert not processes_matching(r"skelfuse (run|view) --config config/zones-example")


def _zone_states_told(u: SceneUpdate) -> bool:
    """Every zone of the scene drawn in a state the daemon sent (not grey 'no data')."""
    zones = [e for e in u.entities if e.id.startswith("zone/")]
    return bool(zones) and all("no data" not in e.texts[0].text for e in zones)

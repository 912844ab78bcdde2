"""The fault matrix: the daemon as a real process, a PLC reader on its pty, real Zenoh
peers on loopback. Each fault with the telegram states it must give and a bound on the
recovery; the telegram stream must never gap by 250 ms or more, and SIGTERM must end the
process within 2 s whatever happened before.

Also covered elsewhere: camera stall and all cameras stalled (test_daemon), bad config at
start and on reload (test_daemon, test_daemon_ops), serial unplugged and back
(test_serial), zone-set switch mid-latch (test_daemon_ops), frozen and blind cameras and a
frame from the future (test_chain, in-process with injected clocks).
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from daemon_process import CONFIG, MAX_GAP_MS, ROOT, Daemon, camera_node, zenoh_peer
from test_daemon_ops import ZONES

from skelfuse.bench.latency import free_port
from skelfuse.outputs.telegram import Telegram
from skelfuse.safety.states import SafetyState, StatusBit

S = SafetyState


def _gaps_ms(telegrams: list[Telegram]) -> float:
    """The largest gap between telegrams by the sender's own timestamps (ms)."""
    ts = [t.timestamp_ms for t in telegrams]
    return max((b - a for a, b in itertools.pairwise(ts)), default=0)


def _status(session: zenoh.Session) -> dict:
    replies = []
    sub = session.declare_subscriber("skelfuse/sim/status", zenoh.handlers.FifoChannel(100))
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not replies:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.05)
            continue
        replies.append(json.loads(s.payload.to_string()))
    sub.undeclare()
    assert replies, "no status within 3 s"
    return replies[0]


def _cell(tmp_path: Path, port: int, extra: str = "") -> Path:
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + extra + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    return cfg


def test_hostile_control_messages_never_stop_the_loop_nor_change_the_verdict(tmp_path: Path):
    port = free_port()
    d = Daemon(tmp_path, config=_cell(tmp_path, port))
    session = zenoh_peer(port)
    try:
        d.pump(5.0)
        before = len(d.telegrams)
        bad = [
            ("robot/state", '{"t": ' + "9" * 5000 + "}"),  # over-long number
            ("robot/state", "[" * 100_000 + "]" * 100_000),  # deep nesting, over 64 KiB
            ("robot/state", '{"t": 1e999, "points": [], "radii": []}'),  # beyond a float
            ("robot/state", '{"t": ' + "1" + "0" * 400 + ', "points": [[0,0,0],[0,0,1]]}'),
            ("robot/state", "[" * 5000 + "]" * 5000),
            ("zone-set", "x" * 100_000),
            ("zone-set", "\udcff"),
            ("reset", '{"zone": "' + "z" * 70_000 + '", "t": 1, "mac": "00"}'),
            ("reset", '{"zone": {"a": [[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]}}'),
        ]
        for key, payload in bad:  # blocking puts: a loaded machine must not drop them
            session.put(
                f"skelfuse/sim/{key}",
                payload.encode("utf-8", "surrogatepass"),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        for k in range(2000):  # a flood (Zenoh may drop some of it: they count as sent)
            session.put("skelfuse/sim/zone-set", f"nope-{k}")
        d.pump(3.0)
        status = _status(session)
        d.pump(0.5)
    finally:
        code, took = d.stop()
        session.close()
    assert code == 0
    assert took < 2.0
    after = d.telegrams[before:]
    assert len(after) > 40  # the loop went on
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS
    assert any(t.state is S.CLEAR for t in after[-20:])  # the verdict never changed by them
    refused = status["refused"]
    assert sum(refused["robot state"].values()) == 5  # a zone-set flood crowds none out
    assert refused["robot state"].get("flood", 0) == 0
    assert sum(refused["reset"].values()) == 2
    assert sum(refused["zone set"].values()) >= 100
    assert status["internal_errors"] == {}
    assert "Traceback" not in d.stderr
    assert max(len(line) for line in d.stderr.splitlines()) < 1200  # never a whole payload


def test_a_reload_mid_intrusion_keeps_the_latch_and_one_that_drops_it_is_refused(tmp_path: Path):
    port = free_port()
    (tmp_path / "reset.key").write_text("a-secret-of-enough-bytes\n")
    cfg = _cell(tmp_path, port, ZONES)
    d = Daemon(tmp_path, config=cfg)
    try:
        d.pump_until(lambda: any(StatusBit.LATCHED in t.status for t in d.telegrams))
        latched = [t for t in d.telegrams if StatusBit.LATCHED in t.status]
        assert latched, "the person stands in the latching zone"
        mark = len(d.telegrams)
        # any [safety] change: before this issue a new judge was built and CLEAR followed
        cfg.write_text(cfg.read_text().replace("hold_ms = 300", "hold_ms = 350"))
        d.proc.send_signal(signal.SIGHUP)
        d.pump(2.0)
        mid = len(d.telegrams)
        cfg.write_text(cfg.read_text().replace('name = "table"', 'name = "bench"'))
        d.proc.send_signal(signal.SIGHUP)
        d.pump(2.0)
    finally:
        code, took = d.stop()
    assert code == 0
    assert took < 2.0
    after = d.telegrams[mark:-1]
    assert all(StatusBit.LATCHED in t.status for t in after)
    assert all(t.state in (S.STOP, S.UNKNOWN) for t in after)
    assert d.telegrams[mid].config_digest != d.telegrams[mark - 1].config_digest  # reloaded
    assert d.telegrams[-2].config_digest == d.telegrams[mid].config_digest  # the 2nd refused
    assert "SIGHUP refused: latched: the reload drops or renames the latched zone(s) table" in (
        d.stderr
    )
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS


def test_a_sighup_storm_and_sigterm_in_every_phase(tmp_path: Path):
    cfg = _cell(tmp_path, free_port())
    d = Daemon(tmp_path, config=cfg)
    try:
        d.pump(3.0)
        for k in range(40):  # reloads that restart the sources (a new fusion mode), quickly
            old, new = ('"improved"', '"paper"') if k % 2 == 0 else ('"paper"', '"improved"')
            cfg.write_text(cfg.read_text().replace(f"mode = {old}", f"mode = {new}"))
            d.proc.send_signal(signal.SIGHUP)
            d.pump(0.02)
        d.pump(4.0)
    finally:
        code, took = d.stop()
    assert code == 0
    assert took < 2.0
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS
    assert d.telegrams[-1].state is S.UNKNOWN  # the last word
    # SIGTERM during start: ends within 2 s
    proc = subprocess.Popen(
        [sys.executable, "-m", "skelfuse", "run", "--config", str(CONFIG)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    time.sleep(0.3)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=10)
    assert time.monotonic() - t0 < 2.0
    assert proc.returncode in (0, -signal.SIGTERM)


def test_disk_full_on_record_stops_recording_not_fusion(tmp_path: Path):
    port = free_port()
    d = Daemon(tmp_path, "--record", "/dev/full", config=_cell(tmp_path, port))
    session = zenoh_peer(port)
    try:
        d.pump_until(lambda: any(t.state is S.CLEAR for t in d.telegrams))  # frames flow
        status = _status(session)
        end = time.monotonic() + 10.0  # a status a second: the next one says it
        while not status["record"].startswith("stopped") and time.monotonic() < end:
            d.pump(0.5)
            status = _status(session)
        d.pump(1.0)
    finally:
        code, _ = d.stop()
        session.close()
    assert code == 0
    assert status["record"].startswith("stopped")
    assert d.stderr.count("recording stopped, fusion goes on") == 1
    assert any(t.state is S.CLEAR for t in d.telegrams[-20:])
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS


def test_zenoh_unreachable_at_start_is_retried_until_it_opens(tmp_path: Path):
    port = free_port()
    squatter = zenoh.Config()  # another session holds the daemon's port at start
    squatter.insert_json5("scouting/multicast/enabled", "false")
    squatter.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    holder = zenoh.open(squatter)
    d = Daemon(tmp_path, config=_cell(tmp_path, port))
    try:
        d.pump(2.0)
        holder.close()  # the port is free now: the daemon's retry takes it
        time.sleep(0.2)
        d.pump(4.0)  # back-off 0.5, 1, 2 s: open within about 3.5 s
        session = zenoh_peer(port)
        try:
            status = _status(session)
        finally:
            session.close()
    finally:
        code, _ = d.stop()
    assert code == 0
    assert status["zenoh"] == "open"
    assert "zenoh session could not be opened" in d.stderr
    assert "zenoh session open" in d.stderr
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS


def test_a_hundred_reloads_that_restart_the_sources_leave_nothing_behind(tmp_path: Path):
    """In-process: threads, file descriptors and queues stay the same over 100 reloads."""
    import gc
    import os
    import threading
    from io import StringIO

    import numpy as np

    from skelfuse.config import load_config
    from skelfuse.service import Daemon as InProcessDaemon

    rec = tmp_path / "rec.jsonl"
    rec.write_text(
        "".join(
            json.dumps({"t": k / 30, "camera": c, "joints": {"pelvis": [0.0, 0.0, 2.0]}}) + "\n"
            for k in range(300)
            for c in ("a", "b")
        )
    )
    eye = np.eye(4).tolist()
    cams = "".join(
        f'[[cameras]]\nname = "{c}"\nsource = "replay"\nreplay = "{rec}"\nto_world = {eye}\n'
        for c in ("a", "b")
    )
    port = free_port()
    cfg = tmp_path / "cell.toml"

    def write(mode: str) -> None:
        cfg.write_text(
            f'[cell]\nname = "leak"\n[fusion]\nmode = "{mode}"\n[zenoh]\n'
            f'listen = ["tcp/127.0.0.1:{port}"]\n{cams}'
        )

    write("improved")
    daemon = InProcessDaemon(load_config(cfg), status_out=StringIO())
    daemon.serial.start()
    daemon.source.start()
    counts = []
    try:
        for k in range(100):
            write("paper" if k % 2 == 0 else "improved")
            assert daemon.reload()
            gc.collect()  # another test's garbage (a pipe, a socket) is not this one's
            counts.append(
                (
                    threading.active_count(),
                    len(os.listdir("/proc/self/fd")),
                    len(daemon.source.queues),
                )
            )
    finally:
        daemon._shutdown()
    assert daemon.reloads == 100
    assert len(set(counts[2:])) == 1, counts[:5] + counts[-5:]


def test_a_frame_from_the_future_over_zenoh_costs_one_frame_not_the_camera(tmp_path: Path):
    """Before: one frame stamped a day ahead left its camera stale for a day (every later
    frame was 'not after the last one'). Now it is refused and the camera goes on."""
    import threading
    from dataclasses import replace

    from skelfuse.bench import safety as bench
    from skelfuse.observation import observation_to_json
    from skelfuse.sim.cell import SimCell, default_cameras, simulate

    sc = next(s for s in bench.scenarios(seed=1, scale=1) if s.name == "walk_past")
    cell = SimCell(cameras=tuple(default_cameras(2)))
    run = simulate(sc.motion, cell, ["mediapipe_2d"], ["improved"], seed=1)[
        ("mediapipe_2d", "improved")
    ]
    frames = sorted(run.observations, key=lambda o: o.t)
    port = free_port()
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        CONFIG.read_text().replace('source = "sim"', 'source = "zenoh"')
        + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
    )
    d = Daemon(tmp_path, config=cfg)
    node = zenoh_peer(port)
    stop = threading.Event()
    sent_future = threading.Event()

    span = frames[-1].t + 1 / 30

    def publish() -> None:
        start = time.time()
        seq: dict[str, int] = {}
        for k in range(4 * len(frames)):  # the clip over and over
            obs = replace(
                frames[k % len(frames)], t=frames[k % len(frames)].t + (k // len(frames)) * span
            )
            while not stop.is_set() and time.time() < start + obs.t:
                time.sleep(0.002)
            if stop.is_set():
                return
            t = start + obs.t
            key = f"skelfuse/sim/camera/{obs.camera}/observation"
            seq[obs.camera] = n = seq.get(obs.camera, -1) + 1  # a camera node numbers its frames
            if obs.t > 4.0 and obs.camera == "left" and not sent_future.is_set():
                node.put(key, observation_to_json(replace(obs, t=t + 86_400.0, seq=n)))
                sent_future.set()
                continue
            node.put(key, observation_to_json(replace(obs, t=t, seq=n)))

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        assert d.pump_until(sent_future.is_set, 20.0)
        mark = len(d.telegrams)
        d.pump(4.0)

        def both_cameras_clear() -> bool:  # the walk past may be near a zone just now
            return any(t.state is S.CLEAR and t.cameras_ok == 2 for t in d.telegrams[mark:])

        back = d.pump_until(both_cameras_clear, 10.0)
        status = _status(node)
    finally:
        stop.set()
        publisher.join(2.0)
        code, _ = d.stop()
        node.close()
    assert code == 0
    assert back  # both cameras ok and the cell CLEAR again after the frame from the future
    assert status["cameras"]["left"]["state"] == "streaming"
    assert status["source"]["zenoh"]["rejected"]["left"] >= 1
    assert "ahead of this box's clock" in d.stderr


def test_a_frozen_then_a_blind_camera_count_as_stale(tmp_path: Path):
    """right repeats one frame from 4 s on (streams, does not see), left's depth goes
    empty from 7 s on: degraded (one camera counted), then UNKNOWN; never CLEAR on them."""
    port = free_port()
    d = Daemon(
        tmp_path,
        "--sim-fault",
        "right:freeze:4",
        "--sim-fault",
        "left:blind:7",
        config=_cell(tmp_path, port),
    )
    session = zenoh_peer(port)
    try:
        assert d.pump_until(
            lambda: any(t.state is S.CLEAR and t.cameras_ok == 2 for t in d.telegrams), 20.0
        )
        # right frozen: one camera counted for half a second on end (a camera late for a
        # moment on a loaded machine also counts one, but not for that long)
        assert d.pump_until(
            lambda: len(d.telegrams) > 15 and all(t.cameras_ok == 1 for t in d.telegrams[-15:]),
            10.0,
        )
        one = len(d.telegrams) - 1
        status_one = _status(session)
        assert d.pump_until(  # left blind
            lambda: all(t.cameras_ok == 0 for t in d.telegrams[-15:]), 10.0
        )
        none = len(d.telegrams) - 15
        d.pump(1.0)
    finally:
        code, _ = d.stop()
        session.close()
    assert code == 0
    assert StatusBit.DEGRADED in d.telegrams[one].status
    assert status_one["cameras"]["right"]["state"] == "stale"
    assert all(t.state is S.UNKNOWN for t in d.telegrams[none:])
    assert StatusBit.FAIL_SAFE in d.telegrams[none].status
    assert "camera right: streaming -> stale" in d.stderr
    assert "camera left: streaming -> stale" in d.stderr
    assert _gaps_ms(d.telegrams) < MAX_GAP_MS


def test_a_camera_node_retries_its_zenoh_session_until_it_opens(tmp_path: Path):
    port = free_port()
    squatter = zenoh.Config()
    squatter.insert_json5("scouting/multicast/enabled", "false")
    squatter.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    holder = zenoh.open(squatter)
    cfg = _cell(tmp_path, port, '\n[daemon]\nnode = "box1"\n')
    node = camera_node(cfg)
    got = 0
    try:
        time.sleep(3.0)
        assert node.poll() is None, "the node gave up instead of retrying"
        holder.close()
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and got <= 10:  # the node's first frames may be few
            try:
                peer = zenoh_peer(port)
            except zenoh.ZError:
                time.sleep(0.5)
                continue
            sub = peer.declare_subscriber(
                "skelfuse/sim/camera/*/observation", zenoh.handlers.FifoChannel(1000)
            )
            time.sleep(1.0)
            while sub.try_recv() is not None:
                got += 1
            sub.undeclare()
            peer.close()
    finally:
        t0 = time.monotonic()
        node.terminate()
        _, err = node.communicate(timeout=10)
        took = time.monotonic() - t0
    assert got > 10, err
    assert "zenoh session could not be opened" in err
    assert "zenoh session open" in err
    assert took < 2.0
    assert node.returncode == 0

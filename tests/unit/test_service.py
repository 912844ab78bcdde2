"""The daemon's loop in-process, on injected monotonic and wall clocks: heartbeat, status,
watchdog, readiness, a frame's telegram, shutdown; the reload plan. No wall-clock sleeps:
the test steps the clock and the loop. Real parts where they run here: a real
``NOTIFY_SOCKET`` listener, the real pty line, a real Zenoh session on loopback."""

from __future__ import annotations

import io
import os
import socket
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from skelfuse.bench import safety as bench
from skelfuse.bench.latency import free_port
from skelfuse.config import ZenohConfig, loads_config
from skelfuse.monitoring import CameraState as C
from skelfuse.observation import Observation, parse_observation
from skelfuse.outputs.telegram import Telegram
from skelfuse.safety.states import SafetyState
from skelfuse.service import Daemon, Every, Notifier
from skelfuse.service.control import ControlInbox
from skelfuse.service.cpu import PM_QOS, WakeupLatency
from skelfuse.service.recorder import Recorder
from skelfuse.service.reload import plan
from skelfuse.service.status import CameraWatch, readiness
from skelfuse.skeleton import N_JOINTS


class Clock:
    """Seconds set by the test."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Loop:
    """A daemon with injected clocks, its telegrams recorded as offered to the line, its
    notify socket read as systemd would."""

    def __init__(self, tmp_path: Path, heartbeat_ms: int = 50) -> None:
        self.mono, self.wall = Clock(100.0), Clock(1_800_000_000.0)
        cfg = bench._cell_config(separation=False)
        cfg = replace(
            cfg,
            zenoh=ZenohConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)),
            daemon=replace(cfg.daemon, heartbeat_ms=heartbeat_ms),
        )
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(tmp_path / "notify.sock"))
        self.sock.setblocking(False)
        env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "400000"}
        self.out = io.StringIO()
        self.d = Daemon(
            cfg, status_out=self.out, clock=self.mono, wall=self.wall, notifier=Notifier(env)
        )
        self.telegrams: list[Telegram] = []
        offer = self.d.serial.offer

        def record(t: Telegram, tag: float | None = None) -> None:
            self.telegrams.append(t)
            offer(t, tag=tag)

        self.d.serial.offer = record  # type: ignore[method-assign]
        self.d.start(sources=False)
        self.messages: list[str] = []

    def at(self, dt: float) -> None:
        """Advance both clocks by ``dt`` and run one turn of the loop."""
        self.mono.t += dt
        self.wall.t += dt
        assert self.d.step()
        self.read()

    def read(self) -> None:
        while True:
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return

    def close(self) -> None:
        self.d._shutdown()
        self.read()
        self.sock.close()


@pytest.fixture
def loop(tmp_path: Path):
    lp = Loop(tmp_path)
    yield lp
    if lp.sock.fileno() != -1:
        lp.close()


def test_heartbeat_status_and_watchdog_follow_the_injected_clock(loop: Loop):
    loop.at(0.0)
    assert len(loop.telegrams) == 1  # a heartbeat at once
    assert loop.out.getvalue().count("\n") == 2  # the pty line, then the first status
    for _ in range(4):
        loop.at(0.01)  # 40 ms: under the 50 ms heartbeat
    assert len(loop.telegrams) == 1
    loop.at(0.01)
    assert len(loop.telegrams) == 2  # 50 ms after the first
    for _ in range(95):  # to 1.0 s after the start, in 10 ms turns
        loop.at(0.01)
    assert 20 <= len(loop.telegrams) <= 21  # every 50 ms, however the turns fall
    assert loop.out.getvalue().count("\n") == 3  # the status once a second
    watchdogs = [m for m in loop.messages if m == "WATCHDOG=1"]
    assert len(watchdogs) == 6  # every 0.2 s (half of WATCHDOG_USEC): 0, 0.2, ... 1.0
    assert all(t.state is SafetyState.UNKNOWN for t in loop.telegrams)  # nothing seen yet


def test_readiness_waits_for_the_cameras_then_the_start_timeout(loop: Loop):
    loop.at(0.0)
    loop.at(5.0)
    assert not any(m.startswith("READY=1") for m in loop.messages)
    loop.at(5.1)  # past start_timeout_s (10 s): ready, degraded, and says why
    ready = [m for m in loop.messages if m.startswith("READY=1")]
    assert len(ready) == 1
    assert "degraded: not streaming: left, right" in ready[0]
    loop.close()
    assert loop.messages[-1] == "STOPPING=1"


def test_a_frame_gets_its_telegram_and_defers_the_heartbeat(loop: Loop):
    loop.at(0.0)
    joints = np.full((N_JOINTS, 3), np.nan)
    joints[0] = [0.0, 0.0, 2.0]
    loop.mono.t += 0.03
    loop.wall.t += 0.03
    assert loop.d.handle_arrivals([(loop.mono.t, Observation(loop.wall.t, "left", joints))])
    assert len(loop.telegrams) == 2  # the frame's own
    assert loop.d.fuser_frames == 1
    loop.d._heartbeat.last = loop.mono.t  # as step() does after a fused frame
    loop.at(0.04)  # 40 ms after the frame: no heartbeat yet
    assert len(loop.telegrams) == 2
    loop.at(0.01)
    assert len(loop.telegrams) == 3


def test_shutdown_sends_a_last_unknown_telegram(loop: Loop):
    loop.at(0.0)
    loop.close()
    assert loop.d.serial.state == "closed"
    assert loop.telegrams[-1].state is SafetyState.UNKNOWN


def test_every_is_due_once_per_period_and_reset_makes_it_due_now():
    e = Every(0.05)
    assert e.due(10.0)
    assert not e.due(10.049)
    assert e.left(10.049) == pytest.approx(0.001)
    assert e.due(10.05)
    e.reset()
    assert e.due(10.06)


def test_the_control_inbox_refuses_a_flood_of_one_kind_only():
    import threading

    inbox = ControlInbox(threading.Event(), limit=3)
    for k in range(10):
        inbox.put("zone-set", f"set{k}".encode())
    inbox.put("robot", b"{}")
    items, flooded = inbox.take()
    assert [k for k, _ in items] == ["zone-set"] * 3 + ["robot"]
    assert flooded == {"zone-set": 7}
    assert inbox.take() == ([], {})
    inbox.put("reset", b"x" * 100_000)
    ((_, payload),) = inbox.take()[0]
    assert 65536 < len(payload) < 100_000  # cut, one byte over the limit: still "too long"


CELL = """
[cell]
name = "c"
[[cameras]]
name = "a"
source = "sim"
to_world = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]
"""


def test_the_reload_plan_rebuilds_only_what_changed():
    base = loads_config(CELL, "base")
    same = plan(base, loads_config(CELL, "same"), b"", b"")
    assert same.nothing
    zones = (
        CELL + '[[zones]]\nname = "z"\nlevel = "warning"\nshape = "box"\n'
        "min = [0, 0, 0]\nmax = [1, 1, 1]\n"
    )
    p = plan(base, loads_config(zones, "zones"), b"", b"")
    assert p.changed == ("zones",)
    assert not (p.sources)
    assert not (p.zenoh)
    assert not (p.serial)
    p = plan(base, loads_config(CELL + '[serial]\nport = "/dev/ttyUSB0"\n', "serial"), b"", b"")
    assert (p.serial, p.sources, p.zenoh) == (True, False, False)
    p = plan(base, loads_config(CELL.replace('"c"', '"d"'), "cell"), b"", b"")
    assert p.zenoh
    assert p.sources
    p = plan(base, base, b"{a: 1}", b"{a: 2}")
    assert p.changed == ("zenoh (the JSON5 file)",)
    assert p.zenoh
    assert p.sources
    p = plan(base, loads_config(CELL + '[fusion]\nmode = "paper"\n', "fusion"), b"", b"")
    assert (p.sources, p.zenoh) == (True, False)


def test_frames_are_taken_in_capture_order_and_a_replay_ends_when_drained():
    import threading
    from types import SimpleNamespace

    from skelfuse.service.loop import replay_done, take_frames
    from skelfuse.sources import FrameQueue

    queues = {c: FrameQueue(c) for c in ("left", "right")}
    nothing = np.full((N_JOINTS, 3), np.nan)
    for t, cam in ((0.10, "left"), (0.05, "right"), (0.133, "left"), (0.083, "right")):
        queues[cam].put(Observation(t, cam, nothing))
    source = SimpleNamespace(queues=queues, finished=threading.Event())
    source.finished.set()
    assert not replay_done(source, exit_at_end=True)  # frames still queued
    taken = take_frames(source)
    assert [(o.camera, o.t) for _, o in taken] == [
        ("right", 0.05),
        ("right", 0.083),
        ("left", 0.10),
        ("left", 0.133),
    ]
    assert replay_done(source, exit_at_end=True)
    assert not replay_done(source, exit_at_end=False)


def test_the_fused_rate_of_a_status_right_after_another_is_over_the_longer_interval():
    from skelfuse.service.status import RateMeter

    m = RateMeter()
    assert m.rate(0.0) == 0.0  # the start
    m.count = 30
    assert m.rate(1.0) == pytest.approx(30.0)
    m.count = 60
    assert m.rate(2.0) == pytest.approx(30.0)
    m.count = 61  # a camera changes state 10 ms later: a status at once
    assert m.rate(2.01) == pytest.approx(31 / 1.01)  # since 1.0 s, not 1 frame / 10 ms
    m.count = 90
    assert m.rate(3.0) == pytest.approx(30.0)  # since 2.0 s


def test_readiness_names_what_is_missing_only_after_the_start_timeout():

    both = {"left": C.STREAMING, "right": C.STREAMING}
    one = {"left": C.STREAMING, "right": C.STALE}
    assert readiness(both, "open", "open", True, timed_out=False) == "started"
    assert readiness(one, "open", "open", True, timed_out=False) is None
    assert readiness(both, "retrying", "open", True, timed_out=False) is None
    assert readiness(both, "open", "closed", False, timed_out=False) is None
    said = readiness(one, "retrying", "retrying (refused)", False, timed_out=True)
    assert said == (
        "started (degraded: not streaming: right; Zenoh retrying (refused); serial retrying)"
    )


def test_the_camera_watch_logs_each_change_and_each_new_drop_once(caplog: pytest.LogCaptureFixture):

    watch = CameraWatch()
    with caplog.at_level("INFO", logger="skelfuse"):
        assert watch.changed({"left": C.STREAMING})  # the first look: a status, no log
        assert not watch.changed({"left": C.STREAMING})
        assert watch.changed({"left": C.STALE})
        watch.drops({"left": 3})
        watch.drops({"left": 3})
        watch.drops({"left": 5})
        fresh = CameraWatch()  # a restarted source: its drops are logged again
        fresh.drops({"left": 1})
    lines = [r.getMessage() for r in caplog.records]
    assert lines == [
        "camera left: streaming -> stale",
        "camera left: 3 frames dropped so far (the fusion loop fell behind)",
        "camera left: 5 frames dropped so far (the fusion loop fell behind)",
        "camera left: 1 frames dropped so far (the fusion loop fell behind)",
    ]


def test_a_recording_that_cannot_be_written_stops_and_says_why(tmp_path: Path):

    obs = Observation(1.5, "left", np.zeros((N_JOINTS, 3)), seq=4)
    rec = Recorder(tmp_path / "rec.jsonl")
    rec.write(obs)
    rec.close()

    line = (tmp_path / "rec.jsonl").read_text().splitlines()[0]
    back = parse_observation(line, "rec.jsonl", 1)
    assert (back.camera, back.t, back.seq) == ("left", 1.5, 4)
    full = Recorder(Path("/dev/full"))
    full.write(replace(obs, joints=np.ones((N_JOINTS, 3))))
    for _ in range(2000):  # past the file's buffer: the write reaches the device
        full.write(obs)
        if full.state != "on":
            break
    assert full.state.startswith("stopped (No space left on device")
    full.write(obs)  # stopped: no more writes, no exception
    assert Recorder(None).state == "off"


def test_the_cpu_wakeup_latency_is_held_while_the_file_is_open(tmp_path: Path):
    request = tmp_path / "cpu_dma_latency"  # a stand-in that takes the write like the device
    request.write_bytes(b"")
    cpu = WakeupLatency(request)
    cpu.hold(0)
    assert cpu.state == "held (0 us)"
    assert request.read_bytes() == struct.pack("=i", 0)
    cpu.hold(0)  # the same request again: nothing reopened
    cpu.hold(50)
    assert cpu.state == "held (50 us)"
    cpu.release()
    assert cpu.state == "off"
    cpu.hold(None)
    assert cpu.state == "off"
    missing = WakeupLatency(tmp_path / "none")
    missing.hold(0)
    assert missing.state == "not held (No such file or directory)"


@pytest.mark.skipif(not PM_QOS.exists() or os.geteuid() != 0, reason="needs root and PM QoS")
def test_the_daemon_holds_the_kernels_pm_qos_request_until_it_stops(loop: Loop):
    def held() -> bool:
        fds = Path("/proc/self/fd")
        return any(os.readlink(fd) == str(PM_QOS) for fd in fds.iterdir() if fd.is_symlink())

    assert loop.d.cpu.state == "held (0 us)"
    assert held()
    loop.at(1.0)
    status = loop.d.status_message(1.0, loop.d._last_verdict(), {})
    assert status["cpu_wakeup_latency"] == "held (0 us)"
    loop.close()
    assert not held()


_SIGNAL_WHILE_LOCKED = """
import os, signal, sys, threading, time
sys.path.insert(0, sys.argv[1])
from skelfuse.service.loop import install_signals
woken, stopped = threading.Event(), threading.Event()
install_signals(lambda *_: stopped.set(), lambda *_: woken.set())
# The main thread holds the lock of the event a handler would set (as the loop's wait
# does for a moment after each timeout) when the signal's handler runs.
with woken._cond:
    os.kill(os.getpid(), signal.SIGHUP)
    time.sleep(0.05)  # a pending handler runs here, in this thread
print("reload" if woken.wait(2.0) else "no reload", flush=True)
os.kill(os.getpid(), signal.SIGTERM)
print("stop" if stopped.wait(2.0) else "no stop", flush=True)
"""


def test_a_signal_while_the_loop_holds_its_events_lock_is_relayed_not_deadlocked():
    """A handler that set the event itself would wait for ever on the lock its own thread
    holds (a SIGHUP storm hung the daemon so); the relay thread sets it once released."""
    import subprocess
    import sys

    daemon_dir = Path(__file__).resolve().parents[2] / "daemon"
    done = subprocess.run(
        [sys.executable, "-c", _SIGNAL_WHILE_LOCKED, str(daemon_dir)],
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert done.stdout.split() == ["reload", "stop"], done.stderr

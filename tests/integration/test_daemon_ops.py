"""Running the daemon for months: status at once on a camera's change, SIGHUP reload,
journald with structured fields. Real processes, real Zenoh, a real journal socket."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from daemon_process import ROOT, Daemon, one_person_config, validate_all, zenoh_peer

from skelfuse.bench.latency import free_port
from skelfuse.safety.commands import signed_command
from skelfuse.safety.states import SafetyState, StatusBit


def _watch_status(port: int) -> tuple[zenoh.Session, list[dict[str, Any]], Any]:
    session = zenoh_peer(port)
    got: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            got.append(json.loads(sample.payload.to_string()))

    return session, got, session.declare_subscriber("skelfuse/sim/status", on_sample)


def test_status_goes_out_at_once_when_a_camera_goes_stale(tmp_path: Path):
    port = free_port()
    cfg = tmp_path / "cell.toml"
    cfg.write_text(one_person_config() + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    d = Daemon(tmp_path, "--sim-stall", "right:3", config=cfg)
    session, got, sub = _watch_status(port)
    try:
        # the stall counts from the simulation's start (seconds after a cold start): wait
        # for the state, then a little more
        def went_stale() -> bool:
            seen = [s["cameras"]["right"]["state"] for s in list(got)]
            return "stale" in seen[seen.index("streaming") :] if "streaming" in seen else False

        assert d.pump_until(went_stale, 30.0), "right never went stale after streaming"
        d.pump(0.5)
    finally:
        d.stop()
        sub.undeclare()
        session.close()
    states = [(s["cameras"]["right"]["state"], s) for s in got]
    first_stale = next(
        i
        for i, (st, _) in enumerate(states)
        if st == "stale" and i > 0 and states[i - 1][0] == "streaming"
    )
    status = states[first_stale][1]
    # published on the change (not at the next 1 s tick): within 100 ms of the last frame
    assert status["cameras"]["right"]["age_ms"] < 100 + 60
    assert status["cameras"]["left"]["state"] == "streaming"
    assert status["cameras"]["left"]["rate_hz"] > 10
    assert status["cameras"]["left"]["latency_ms"]["p50"] > 0
    assert status["processing_ms"]["p99"] > 0
    assert "camera right: streaming -> stale" in d.stderr


def test_sighup_reloads_a_valid_config_and_keeps_the_running_one_on_a_bad_one(tmp_path: Path):
    cfg = tmp_path / "cell.toml"
    base = one_person_config() + "\n[zenoh]\nlisten = []\n"
    cfg.write_text(base + "[serial]\nport = 'pty'\nconnection_id = 1\n")
    d = Daemon(tmp_path, config=cfg)
    assert d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams))
    before = d.telegrams[-1]
    assert before.connection_id == 1
    cfg.write_text(base + "[serial]\nport = 'pty'\nconnection_id = 7\n")
    d.proc.send_signal(signal.SIGHUP)
    d.checker.connection_id = None  # the PLC would be told of the new id with the new layout
    d.pump_until(
        lambda: any(
            t.connection_id == 7 and t.state is SafetyState.CLEAR for t in d.telegrams[-30:]
        )
    )
    after = d.telegrams[-1]
    assert after.connection_id == 7
    assert after.config_digest != before.config_digest
    assert any(t.state is SafetyState.CLEAR for t in d.telegrams[-30:])  # still fusing
    cfg.write_text(base + "[serial]\nport = 'pty'\nconection_id = 9\n")  # a typo
    d.proc.send_signal(signal.SIGHUP)
    d.pump(2.0)
    code, _ = d.stop()
    assert code == 0
    last_good = [t for t in d.telegrams if t.state is not SafetyState.UNKNOWN][-1]
    assert last_good.connection_id == 7  # the running config stayed
    assert last_good.config_digest == after.config_digest
    assert "serial.conection_id: unknown key (did you mean 'connection_id'?)" in d.stderr
    assert "the running config stays" in d.stderr
    assert "config reloaded" in d.stderr


JOURNAL = Path("/run/systemd/journal/socket")


def _journal_fields(datagram: bytes) -> dict[str, str]:
    """The journal's native protocol: KEY=value lines (binary-safe form not used here)."""
    out = {}
    for line in datagram.decode(errors="replace").split("\n"):
        key, eq, value = line.partition("=")
        if eq:
            out[key] = value
    return out


@pytest.mark.skipif(JOURNAL.exists(), reason="a real journald runs here; not taking its socket")
@pytest.mark.skipif(os.geteuid() != 0, reason="binding the journal socket needs root")
def test_under_systemd_it_logs_to_journald_with_camera_fields(tmp_path: Path):
    JOURNAL.parent.mkdir(parents=True, exist_ok=True)
    journal = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    journal.bind(str(JOURNAL))
    journal.settimeout(0.05)
    try:
        # systemd tells a service its stderr is the journal by naming that stream's inode
        err_file = tmp_path / "stderr"
        err_file.touch()
        st = err_file.stat()
        env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
        cfg = tmp_path / "cell.toml"
        cfg.write_text(one_person_config() + "\n[zenoh]\nlisten = []\n")
        d = Daemon(tmp_path, "--sim-stall", "right:2", config=cfg, env=env, stderr_path=err_file)
        entries: list[dict[str, str]] = []
        deadline = time.monotonic() + 30.0  # the stall counts from the simulation's start
        while time.monotonic() < deadline and not any(
            "streaming -> stale" in e.get("MESSAGE", "") for e in entries
        ):
            d.pump(0.1)
            try:
                while True:
                    entries.append(_journal_fields(journal.recv(65536)))
            except (TimeoutError, BlockingIOError):
                pass
        d.stop()
    finally:
        journal.close()
        JOURNAL.unlink(missing_ok=True)
    assert any(e.get("MESSAGE", "").startswith("skelfuse ") for e in entries), entries[:3]
    stale = [e for e in entries if "streaming -> stale" in e.get("MESSAGE", "")]
    assert stale, [e.get("MESSAGE") for e in entries]
    assert stale[0]["SKELFUSE_CAMERA"] == "right"
    assert stale[0]["SYSLOG_IDENTIFIER"] == "skelfuse"
    assert stale[0]["PRIORITY"] == "4"  # warning


ZONES = """
[safety]
zone_set = "run"
hold_ms = 300
reset_secret_file = "reset.key"

[[zones]]
name = "table"
set = "run"
level = "protective"
shape = "box"
min = [-2.0, 0.3, 0.0]
max = [2.0, 2.0, 2.2]
restart_interlock = true

[[zones]]
name = "far"
set = "idle"
level = "protective"
shape = "cylinder"
center = [0.0, -4.0]
radius = 0.5
z_min = 0.0
z_max = 2.0
"""


SECRET = b"a-secret-of-enough-bytes"


def _signed(zone_set: str) -> str:
    """A signed zone-set switch of cell ``sim`` (the secret of ``_zone_cell``)."""
    return json.dumps(signed_command(SECRET, "zone-set", "sim", zone_set, time.time()))


def _zone_cell(tmp_path: Path, port: int, interlock: bool = True) -> Path:
    (tmp_path / "reset.key").write_text("a-secret-of-enough-bytes\n")
    cfg = tmp_path / "cell.toml"
    zones = ZONES if interlock else ZONES.replace("restart_interlock = true", "")
    cfg.write_text(one_person_config() + zones + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    return cfg


def test_zones_in_the_telegram_and_on_zenoh_and_a_latch_refuses_switches_and_resets(
    tmp_path: Path,
):

    port = free_port()
    d = Daemon(tmp_path, config=_zone_cell(tmp_path, port))
    session = zenoh_peer(port)
    zones: list[dict[str, Any]] = []
    sub = session.declare_subscriber("skelfuse/sim/zones", zenoh.handlers.FifoChannel(100_000))

    def drain() -> None:
        while (s := sub.try_recv()) is not None:
            zones.append(json.loads(s.payload.to_string()))

    try:
        for _ in range(30):
            d.pump(0.2)
            drain()
        in_run = len(d.telegrams)
        session.put("skelfuse/sim/reset", json.dumps({"zone": "table", "t": 1.0, "mac": "00" * 32}))
        session.put("skelfuse/sim/zone-set", "idle")  # a plain name: refused (unsigned)
        session.put("skelfuse/sim/zone-set", _signed("idle"))  # away from a latched set
        d.pump(1.0)
        session.put("skelfuse/sim/zone-set", _signed("nope"))
        d.pump(1.0)
    finally:
        code, _ = d.stop()
        drain()
        sub.undeclare()
        session.close()
    assert code == 0
    run, after = d.telegrams[:in_run], d.telegrams[in_run:-1]
    stops = [t for t in run if t.state is SafetyState.STOP]
    assert stops, "the person stands in the protective zone"
    assert all(t.zone_states == 0xFFFE for t in stops)  # slot 0 STOP (2), slots 1-7 unknown
    assert all(t.zone_set == 0 for t in run + after)  # every switch refused
    assert StatusBit.LATCHED in stops[-1].status  # restart interlock
    assert all(StatusBit.LATCHED in t.status and t.state is not SafetyState.CLEAR for t in after)
    assert "switch to 'idle': unsigned:" in d.stderr
    assert "switch to 'idle': latched: latched: zone set 'run' holds table" in d.stderr
    assert "switch to 'nope': unknown-set: no zone set 'nope' (sets: run, idle)" in d.stderr
    assert "zone 'table': wrong-mac" in d.stderr
    schema = json.loads((ROOT / "docs" / "schemas" / "zones.json").read_text())
    got = zones
    assert len(got) > 100
    validate_all(got, schema)
    seqs = [m["seq"] for m in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    stop_msgs = [m for m in got if m["state"] == "stop"]
    assert stop_msgs
    assert stop_msgs[-1]["zones"] == [
        {"name": "table", "state": "stop", "distance_m": 0.0, "persons": [0]}
    ]
    assert stop_msgs[-1]["latched"] == ["table"]
    assert {m["zone_set"] for m in got} == {"run"}


def test_a_zone_set_switch_shows_in_every_telegram_and_the_new_set_starts_held(tmp_path: Path):
    port = free_port()
    d = Daemon(tmp_path, config=_zone_cell(tmp_path, port, interlock=False))
    session = zenoh_peer(port)
    marks = []
    try:
        d.pump(5.0)
        for name in ("idle", "run"):
            marks.append(len(d.telegrams))
            session.put("skelfuse/sim/zone-set", _signed(name))
            d.pump(2.0)
        marks.append(len(d.telegrams))
    finally:
        code, _ = d.stop()
        session.close()
    assert code == 0
    before, idle, run = (d.telegrams[a:b] for a, b in zip([0, *marks], marks, strict=False))
    assert any(t.state is SafetyState.STOP for t in before)
    assert all(t.zone_set == 0 for t in before)
    first = next(i for i, t in enumerate(idle) if t.zone_set == 1)
    assert all(t.zone_set == 1 for t in idle[first:])  # from the switch's telegram on
    # the set switched in starts held: UNKNOWN for the hold (300 ms), then its own evidence
    assert idle[first].state is SafetyState.UNKNOWN
    assert idle[first].zone(0) is SafetyState.UNKNOWN
    clear = next(i for i, t in enumerate(idle) if i > first and t.state is SafetyState.CLEAR)
    # (telegram stamps are taken when sent, a few ms after their verdicts)
    assert 0.28 <= (idle[clear].timestamp_ms - idle[first].timestamp_ms) / 1000.0 < 1.0
    assert idle[clear].zone_states == 0xFFFC
    back = next(i for i, t in enumerate(run) if t.zone_set == 0)
    assert run[back].state is SafetyState.UNKNOWN  # held again, not STOP-free nor CLEAR
    assert all(t.state is not SafetyState.CLEAR for t in run[back:])
    assert any(t.state is SafetyState.STOP for t in run[back:])
    assert "zone set is now 'idle'" in d.stderr
    assert (
        len({t.config_digest for t in d.telegrams}) == 1
    )  # the digest is the file's, not the set's


def test_separation_monitoring_from_a_zenoh_robot_state_and_its_loss(tmp_path: Path):
    port = free_port()
    cfg = tmp_path / "cell.toml"
    robot = (
        '\n[robot]\nsource = "zenoh"\nreaction_time_s = 0.1\nstopping_time_s = 0.1\n'
        "stopping_distance_m = 0.05\nstaleness_ms = 150\n"
    )
    cfg.write_text(one_person_config() + robot + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    d = Daemon(tmp_path, config=cfg)
    session = zenoh_peer(port)

    def put_robot(y: float) -> None:
        state = {
            "t": time.time(),
            "points": [[0.0, y, 0.0], [0.0, y, 2.0]],
            "radii": [0.1],
            "speed": 0.5,
        }
        session.put("skelfuse/sim/robot/state", json.dumps(state))

    try:
        marks = {}
        for phase, y in (("far", -3.0), ("near", 0.9), ("gone", None)):
            marks[phase] = len(d.telegrams)
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                if y is not None:
                    put_robot(y)
                d.pump(0.05)
    finally:
        code, _ = d.stop()
        session.close()
    assert code == 0
    far = d.telegrams[marks["far"] : marks["near"]]
    near = d.telegrams[marks["near"] + 10 : marks["gone"]]
    gone = d.telegrams[marks["gone"] + 10 : -1]
    clear = [t for t in far if t.state is SafetyState.CLEAR]
    assert clear, "a robot 3 m behind the table is far enough"
    assert all(t.required_separation_mm < 0xFFFF for t in clear)
    assert all(t.min_separation_mm > t.required_separation_mm for t in clear)
    stops = [t for t in near if t.state is SafetyState.STOP]
    assert stops, "a robot column in front of the person is under S_p"
    assert all(t.min_separation_mm < t.required_separation_mm for t in stops)
    assert gone
    assert all(t.state is SafetyState.UNKNOWN for t in gone)  # robot state stale
    assert StatusBit.FAIL_SAFE in gone[-1].status

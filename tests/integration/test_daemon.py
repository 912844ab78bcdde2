"""The daemon as a real process on the sim source: telegrams on a real pty, a real
NOTIFY_SOCKET listener, SIGTERM, a recording that `skelfuse fuse` accepts, fault drills."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_process import CONFIG, ROOT, Daemon, validate_all, zenoh_peer

from skelfuse.bench.latency import free_port
from skelfuse.observation import parse_observation
from skelfuse.outputs.telegram import PERSONS_UNKNOWN
from skelfuse.safety.states import SafetyState, StatusBit


def test_daemon_sends_checked_telegrams_and_talks_to_systemd(tmp_path: Path):
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--record", str(record))
    ready = d.pump_until(
        lambda: (
            any("READY=1" in m for m in d.messages)
            and any(t.state is SafetyState.CLEAR for t in d.telegrams)
        )
    )
    d.pump(3.0)  # watchdog pets and a recording of some length
    code, took = d.stop()
    assert ready, "READY=1 and a CLEAR telegram within 30 s"
    assert code == 0
    assert took < 2.5  # a clean exit within about 2 s of SIGTERM
    # telegrams with a good CRC and a sequence that advances by one
    assert len(d.telegrams) > 60
    assert set(d.checker.faults) <= {"garbage"}, d.checker.faults
    assert d.telegrams[0].state is SafetyState.UNKNOWN  # start-up: it cannot vouch yet
    assert StatusBit.FAIL_SAFE in d.telegrams[0].status
    assert any(t.state is SafetyState.CLEAR for t in d.telegrams)  # no zones: CLEAR when valid
    assert d.telegrams[-1].state is SafetyState.UNKNOWN  # the last word on SIGTERM
    assert d.telegrams[-1].cameras_configured == 2
    joined = "\n".join(d.messages)
    assert "READY=1" in joined
    assert sum(m == "WATCHDOG=1" for m in d.messages) >= 10
    assert "STATUS=" in joined
    assert d.messages[-1] == "STOPPING=1" or "STOPPING=1" in joined
    # the recording is a valid observation file that skelfuse fuse replays
    lines = record.read_text().splitlines()
    assert len(lines) > 150  # 3 s and more of two cameras at about 30 Hz
    assert all('"people"' in x for x in lines)  # the built-in cell: two people
    out = tmp_path / "fused.jsonl"
    cmd = ["fuse", "--config", str(CONFIG), "--in", str(record), "--out", str(out)]
    r = subprocess.run([sys.executable, "-m", "skelfuse", *cmd], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fused = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(fused) == len(lines)
    assert any(f["valid"] for f in fused)
    assert {p["id"] for f in fused for p in f["persons"] if p["state"] == "confirmed"} >= {1, 2}


def test_a_stalled_camera_degrades_and_all_stalled_is_unknown(tmp_path: Path):
    d = Daemon(tmp_path, "--sim-stall", "right:3", "--sim-stall", "left:5")

    def dark_for_a_while() -> bool:  # both streamed, one stalled, then 2 s of dark
        tel = d.telegrams
        fresh = [i for i, t in enumerate(tel) if t.cameras_ok > 0]
        degraded = any(t.cameras_ok == 1 for t in tel)  # a loaded machine's late frames
        return degraded and bool(fresh) and len(tel) - fresh[-1] > 40  # dark a moment only

    # the stalls count from the simulation's start, which a cold start (a fresh clone's
    # first imports) delays by seconds: wait for the state, not for a time
    assert d.pump_until(dark_for_a_while, timeout=40.0), "the cameras never all went stale"
    code, _ = d.stop()
    assert code == 0
    tel = d.telegrams
    degraded = [t for t in tel if StatusBit.DEGRADED in t.status and t.cameras_ok == 1]
    assert degraded, "one stalled camera of two must set the degraded bit"
    streaming = next(i for i, t in enumerate(tel) if t.cameras_ok == 2)
    last_fresh = max(i for i, t in enumerate(tel) if t.cameras_ok > 0)
    assert last_fresh > streaming
    first_dark = last_fresh + 1
    after = tel[first_dark:]
    assert len(after) > 10
    for t in after:  # every camera stale: UNKNOWN with fail-safe, never CLEAR
        assert t.state is SafetyState.UNKNOWN
        assert StatusBit.FAIL_SAFE in t.status
        assert t.cameras_ok == 0
        assert t.data_age_ms == 0xFFFF
    # stale within 100 ms of the last frame (its age was under 100 ms one heartbeat before)
    gap = tel[first_dark].timestamp_ms - tel[last_fresh].timestamp_ms
    assert tel[last_fresh].data_age_ms + gap <= 100 + 60


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("", "[serial]\nbaudrate = 12\n", "serial.baudrate: expected an integer baud rate"),
        (
            "",
            "[serial]\nconnection_id = 70000\n",
            "serial.connection_id: expected an integer 0..65535",
        ),
        ("", "[serial]\nprot = 'pty'\n", "serial.prot: unknown key (did you mean 'port'?)"),
        ("", "[daemon]\nheartbeat_ms = 0\n", "daemon.heartbeat_ms: expected an integer 5..1000"),
        ("", "[zenoh]\nmode = 'router'\n", "zenoh.mode: expected 'peer' or 'client'"),
        ("", "[zenoh]\nlisten = ['7447']\n", "zenoh.listen: expected a list of endpoints"),
        (
            "",
            "[zenoh]\nconfig = 'missing.json5'\n",
            "zenoh.config: expected an existing Zenoh JSON5 file",
        ),
        (
            'source = "sim"',
            'source = "oak"',
            "cameras[0].serial: expected the OAK device's serial number (MXID)",
        ),
        (
            'source = "sim"',
            'source = "replay"',
            "cameras[0].replay: expected the path of a recording",
        ),
        ('name = "right"', 'name = "left"', "cameras: expected unique camera names, got 'left'"),
        ('mode = "improved"', 'mode = "fast"', "fusion.mode: expected one of paper, improved"),
        ('name = "sim"', 'name = "a/b"', "cell.name: expected a non-empty string without '/'"),
        (
            "0.926092360, -0.099838974",
            "2.0, -0.099838974",
            "cameras[0].to_world: expected a rigid transform",
        ),
    ],
)
def test_run_with_a_bad_config_exits_2(tmp_path: Path, old: str, new: str, message: str):
    cfg = tmp_path / "cell.toml"
    text = CONFIG.read_text()
    cfg.write_text(text.replace(old, new, 1) if old else text + "\n" + new)
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert message in r.stderr


def test_zenoh_skeletons_validate_have_no_gap_and_replay_exactly(tmp_path: Path):
    import zenoh

    port = free_port()
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--record", str(record), config=cfg)
    got: list[tuple[str, str, str]] = []
    with zenoh_peer(port) as session:
        # A channel, not a Python callback: Zenoh's receive thread never waits for the GIL
        # (on a busy machine a slow callback backs up the link and the publisher drops).
        sub = session.declare_subscriber("skelfuse/sim/**", zenoh.handlers.FifoChannel(200_000))

        def drain() -> None:
            while (s := sub.try_recv()) is not None:
                got.append((str(s.key_expr), str(s.encoding), s.payload.to_string()))

        for _ in range(35):
            d.pump(0.2)
            drain()
        alive = list(session.liveliness().get("skelfuse/sim/alive"))
        code, _ = d.stop()
        drain()
        sub.undeclare()
    assert code == 0
    assert any(str(r.ok.key_expr) == "skelfuse/sim/alive" for r in alive if r.ok is not None)
    schema = json.loads((ROOT / "docs" / "schemas" / "skeleton.json").read_text())
    status_schema = json.loads((ROOT / "docs" / "schemas" / "status.json").read_text())
    skeletons = [json.loads(p) for k, e, p in got if k == "skelfuse/sim/skeleton"]
    statuses = [json.loads(p) for k, e, p in got if k == "skelfuse/sim/status"]
    assert {e for k, e, _ in got if k.endswith("skeleton")} == {
        "application/json;skelfuse.skeleton/3"
    }
    assert len(skeletons) > 100
    assert statuses
    validate_all(statuses, status_schema)
    validate_all(skeletons, schema)
    seqs = [m["seq"] for m in skeletons]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no gap
    # every camera frame on its own key, in the observation format
    for cam in ("left", "right"):
        frames = [(e, p) for k, e, p in got if k == f"skelfuse/sim/camera/{cam}/observation"]
        assert len(frames) > 50
        assert {e for e, _ in frames} == {"application/json;skelfuse.observation/1"}
        assert parse_observation(frames[-1][1], "zenoh", 1, ["left", "right"]).camera == cam
    # --record, then skelfuse fuse: the same skeletons, line k = published seq k
    out = tmp_path / "fused.jsonl"
    cmd = ["fuse", "--config", str(cfg), "--in", str(record), "--out", str(out)]
    r = subprocess.run([sys.executable, "-m", "skelfuse", *cmd], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fused = [json.loads(x) for x in out.read_text().splitlines()]
    valid = [m for m in skeletons if m["persons"][0]["valid"]]
    assert len(valid) > 50
    for m in valid:
        line = fused[m["seq"]]
        assert line["t"] == m["t"]
        assert line["joints"] == m["persons"][0]["joints"]
        assert line["links"] == m["persons"][0]["links"]
        assert line["radius"] == m["persons"][0]["radius"]
        assert set(line["radius"]) == set(line["joints"])  # a radius for every joint given
        assert all(0.0 < r < 2.0 for r in line["radius"].values())


def test_telegram_version_2_says_how_many_people_are_in_view(tmp_path: Path):
    """``[serial] telegram_version = 2``: byte 25 counts the people placed (the simulated
    cell's two people: 1 or 2 as they are confirmed), 255 while the daemon cannot vouch
    (start-up, the last word on SIGTERM)."""
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        CONFIG.read_text() + "\n[serial]\ntelegram_version = 2\n\n[zenoh]\nlisten = []\n"
    )
    d = Daemon(tmp_path, config=cfg)
    ok = d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams))
    d.pump(0.5)
    d.stop()
    assert ok
    assert not d.checker.faults.keys() - {"garbage"}, d.checker.faults
    assert {t.version for t in d.telegrams} == {2}
    assert d.telegrams[0].persons == PERSONS_UNKNOWN  # start-up: it cannot vouch yet
    clear = [t.persons for t in d.telegrams if t.state is SafetyState.CLEAR]
    assert set(clear) <= {0, 1, 2}
    assert max(clear) >= 1
    assert d.telegrams[-1].persons == PERSONS_UNKNOWN


def test_watch_shows_the_cell_live_with_rates(tmp_path: Path):
    port = free_port()
    cfg = tmp_path / "cell.toml"
    cfg.write_text(CONFIG.read_text() + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    d = Daemon(tmp_path, config=cfg)
    # the cell fusing first (a slow start must not leave the watcher's 6 s without data)
    assert d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams))
    watcher = subprocess.Popen(
        [sys.executable, "-m", "skelfuse", "watch", "--config", str(cfg), "--seconds", "6"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    d.pump(7.0)
    out, err = watcher.communicate(timeout=20)
    d.stop()
    assert watcher.returncode == 0, err
    skel = [x for x in out.splitlines() if "skeleton seq" in x]
    assert skel, out
    assert any("person 1 confirmed" in x or "person 2 confirmed" in x for x in skel), out
    rates = [float(x.split("/s")[0]) for x in skel]
    assert max(rates) > 20  # about 60 fused frames a second from two 30 Hz cameras
    assert any("status" in x for x in out.splitlines())


def test_an_unreachable_zenoh_peer_never_stops_the_plc_line(tmp_path: Path):
    dead = free_port()  # nothing listens there
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        CONFIG.read_text() + f'\n[zenoh]\nlisten = []\nconnect = ["tcp/127.0.0.1:{dead}"]\n'
    )
    d = Daemon(tmp_path, config=cfg)
    cleared = d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams))
    d.pump(1.0)
    code, _ = d.stop()
    assert code == 0
    assert cleared  # fusion and the serial telegram went on
    assert len(d.telegrams) > 60
    assert set(d.checker.faults) <= {"garbage"}


def test_replay_source_plays_a_recording_and_exits_at_its_end(tmp_path: Path, mocap_dir: Path):
    obs = tmp_path / "obs.jsonl"
    clip = str(mocap_dir / "131_02.bvh")  # a real motion of 10 s
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "sim", "--task", clip, "--out", str(obs)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    cfg = tmp_path / "cell.toml"
    text = CONFIG.read_text().replace('source = "sim"', 'source = "replay"\nreplay = "obs.jsonl"')
    cfg.write_text(text + "\n[zenoh]\nlisten = []\n")
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--speed", "4", "--exit-at-end", "--record", str(record), config=cfg)
    end = time.monotonic() + 60
    while d.proc.poll() is None and time.monotonic() < end:
        d.pump(0.2)
    code, _ = d.stop()
    assert code == 0
    assert any(t.state is SafetyState.CLEAR for t in d.telegrams)
    played = record.read_text().splitlines()
    assert len(played) == len(obs.read_text().splitlines())  # every observation used once
    recorded = [json.loads(x) for x in obs.read_text().splitlines()]
    replayed = [json.loads(x) for x in played]
    for cam in ("left", "right"):  # each camera's frames, all of them, in order
        mine = [o["joints"] for o in replayed if o["camera"] == cam]
        assert mine == [o["joints"] for o in recorded if o["camera"] == cam]
    # timing kept at 4 x: the replayed clock spans a quarter of the recorded one
    span = replayed[-1]["t"] - replayed[0]["t"]
    assert abs(span - (recorded[-1]["t"] - recorded[0]["t"]) / 4) < 0.05


def test_a_missing_replay_file_is_a_config_error(tmp_path: Path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text(
        CONFIG.read_text().replace('source = "sim"', 'source = "replay"\nreplay = "gone.jsonl"')
    )
    r = subprocess.run(
        [sys.executable, "-m", "skelfuse", "run", "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "cameras[0].replay: expected an existing recording file" in r.stderr

"""The daemon end to end on the real video with the real model: BlazePose on the host,
skeletons over Zenoh, telegrams on the serial line saying UNKNOWN (never a safety source)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from daemon_process import Daemon, zenoh_peer

from skelfuse.bench.latency import free_port
from skelfuse.observation import read_observations
from skelfuse.safety.states import SafetyState, StatusBit

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
EYE = "[[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]"  # looking along +y


def _config(tmp: Path, table: str, port: int | None = None) -> Path:
    cfg = tmp / "cell.toml"
    listen = f'["tcp/127.0.0.1:{port}"]' if port else "[]"
    cfg.write_text(
        f'[cell]\nname = "sim"\n[zenoh]\nlisten = {listen}\n[[cameras]]\n'
        f'name = "webcam"\nto_world = {EYE}\n{table}\n'
    )
    return cfg


def test_the_daemon_runs_on_the_real_video_with_the_real_model(tmp_path: Path):
    video = SHARED / "video" / "person.avi"
    if not video.is_file():
        pytest.skip(f"the real video is not present at {video}")
    port = free_port()
    table = f'source = "video"\nvideo = "{video}"\nrate_hz = 25\ndistance_m = 2.5'
    cfg = _config(tmp_path, table, port)
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--exit-at-end", "--record", str(record), config=cfg)
    skeletons = []
    with zenoh_peer(port) as session:
        sub = session.declare_subscriber(
            "skelfuse/sim/skeleton", zenoh.handlers.FifoChannel(10_000)
        )
        end = time.monotonic() + 60
        while d.proc.poll() is None and time.monotonic() < end:
            d.pump(0.2)
            while (s := sub.try_recv()) is not None:
                skeletons.append(json.loads(s.payload.to_string()))
        code, _ = d.stop()
        sub.undeclare()
    assert code == 0, d.stderr
    with record.open() as f:
        obs = list(read_observations(f, str(record), ["webcam"]))
    assert len(obs) > 150  # 205 frames, a few skipped at most
    found = [o for o in obs if (o.persons or 0) >= 1]
    assert len(found) > 0.9 * len(obs)  # tracking holds across the video
    assert all(o.people is not None for o in obs)  # the host model sends the people form
    assert any((o.persons or 0) >= 2 for o in obs)  # a passer-by behind, found too
    pelvis = np.array([o.joints[0] for o in found])
    assert np.nanmedian(pelvis[:, 2]) == pytest.approx(2.5, abs=0.3)  # placed at distance_m
    assert d.telegrams
    assert all(t.state is SafetyState.UNKNOWN for t in d.telegrams)  # never a safety source
    assert StatusBit.FAIL_SAFE in d.telegrams[-1].status
    assert "not a safety source" in d.stdout
    valid = [m for m in skeletons if m["persons"][0]["valid"]]
    assert len(valid) > 50  # fused skeletons of the person in the video, over Zenoh


def test_frames_source_reads_image_files(tmp_path: Path):
    coco = SHARED / "photos" / "coco"
    if not coco.is_dir():
        pytest.skip(f"real photos not present at {coco}")
    cfg = _config(tmp_path, f'source = "frames"\nframes = "{coco}/*.jpg"\nrate_hz = 10')
    record = tmp_path / "rec.jsonl"
    d = Daemon(tmp_path, "--exit-at-end", "--record", str(record), config=cfg)
    end = time.monotonic() + 60
    while d.proc.poll() is None and time.monotonic() < end:
        d.pump(0.2)
    code, _ = d.stop()
    assert code == 0, d.stderr
    lines = [json.loads(x) for x in record.read_text().splitlines()]
    assert len(lines) == len(list(coco.glob("*.jpg")))  # one observation per image
    assert sum(len(x["people"]) for x in lines) >= 10  # people in most of the photos
    assert max(len(x["people"]) for x in lines) >= 2  # the group photos

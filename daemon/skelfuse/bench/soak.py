"""The soak benchmark: the daemon on the simulated cell for N minutes, with periodic
reloads (every other one restarting the sources and the fuser) and zone-set switches
over a real Zenoh peer, a PLC reader on the pty. Every interval it samples the resident
memory, open file descriptors, threads, the arrival-to-telegram latency percentiles and
the largest gap between telegrams. Goal: flat after warm-up (RSS growth < 5 MB over 30
minutes after the warm-up, the first fifth of the samples; threads and fds within one of
each other). JSON and a PNG.
"""

from __future__ import annotations

import json
import os
import select
import sys
import tempfile
import threading
import time
from io import StringIO
from pathlib import Path
from typing import Any

import numpy as np

from skelfuse.bench._report import table, write_json
from skelfuse.bench.latency import _rss_mb, free_port
from skelfuse.config import load_config
from skelfuse.outputs.telegram import TelegramChecker
from skelfuse.service import Daemon
from skelfuse.wire import zone_set_key

ROOT = Path(__file__).resolve().parents[3]
ZONES = """
[safety]
hold_ms = {hold}
zone_set_switch = "unsigned"  # a bench on loopback; never in a cell on a shared network

[[zones]]
name = "table"
set = "run"
level = "protective"
shape = "box"
min = [-0.6, -0.6, 0.0]
max = [0.6, 0.35, 2.2]

[[zones]]
name = "aisle"
set = "idle"
level = "warning"
shape = "cylinder"
center = [0.0, 2.5]
radius = 0.5
z_min = 0.0
z_max = 2.0
"""
RSS_GROWTH_GOAL_MB = 5.0
WARMUP_SHARE = 5
"""The first fifth of the samples is warm-up (allocator arenas, Zenoh's and numpy's caches:
measured here, RSS rises for about 6 minutes of a 30-minute soak, then stays within 2 MB)."""


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _config_text(port: int, hold: int, mode: str) -> str:
    base = (ROOT / "config" / "skelfuse.toml").read_text()
    base = base.replace('mode = "improved"', f'mode = "{mode}"')
    return base + ZONES.format(hold=hold) + f'\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n'


def run(
    out_dir: Path, minutes: float = 30.0, interval_s: float = 60.0, reload_every_s: float = 10.0
) -> dict[str, Any]:
    """Soak for ``minutes``; a sample every ``interval_s``."""
    import zenoh

    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "soak.toml"
        path.write_text(_config_text(port, 500, "improved"))
        daemon = Daemon(load_config(path), status_out=StringIO())
        latencies: list[float] = []
        lat_lock = threading.Lock()

        def written(tag: float, t: float, _waited: bool) -> None:
            with lat_lock:
                latencies.append(t - tag)

        daemon.serial.on_written = written
        checker = TelegramChecker(connection_id=1, max_data_age_ms=65_534)
        gaps: list[float] = []
        stop = threading.Event()

        def plc() -> None:
            fd = os.open(daemon.serial.reader_path or "", os.O_RDONLY | os.O_NONBLOCK)
            last = None
            try:
                while not stop.is_set():
                    if select.select([fd], [], [], 0.1)[0]:
                        now = time.monotonic()
                        if checker.feed(os.read(fd, 4096), now):
                            if last is not None:
                                gaps.append(now - last)
                            last = now
            finally:
                os.close(fd)

        loop = threading.Thread(target=daemon.run, name="soak-daemon", daemon=True)
        reader = threading.Thread(target=plc, name="soak-plc", daemon=True)
        reader.start()
        loop.start()
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        time.sleep(1.0)
        peer = zenoh.open(conf)
        samples: list[dict[str, Any]] = []
        start = time.monotonic()
        next_sample = start + interval_s
        next_reload = start + reload_every_s
        reloads = switches = 0
        try:
            while (now := time.monotonic()) - start < minutes * 60.0:
                if now >= next_reload:
                    reloads += 1
                    mode = "paper" if reloads % 4 in (1, 2) else "improved"
                    path.write_text(_config_text(port, 500 + reloads % 2 * 10, mode))
                    daemon.request_reload()
                    switches += 1
                    peer.put(zone_set_key("sim"), "idle" if switches % 2 else "run")
                    next_reload += reload_every_s
                if now >= next_sample:
                    with lat_lock:
                        lat, latencies[:] = list(latencies), []
                    window, gaps[:] = list(gaps), []
                    p50, p99 = (np.percentile(lat, [50, 99]) * 1e3).tolist() if lat else (0, 0)
                    samples.append(
                        {
                            "t_s": round(now - start, 1),
                            "rss_mb": round(_rss_mb(), 2),
                            "fds": _fds(),
                            "threads": threading.active_count(),
                            "latency_p50_ms": round(p50, 3),
                            "latency_p99_ms": round(p99, 3),
                            "max_gap_ms": round(max(window, default=0.0) * 1e3, 1),
                            "telegrams": daemon.serial.sent,
                            "reloads": daemon.reloads,
                        }
                    )
                    s = samples[-1]
                    sys.stderr.write(
                        f"[soak] {s['t_s']:.0f} s: RSS {s['rss_mb']:.1f} MB, {s['fds']} fds, "
                        f"{s['threads']} threads, latency p99 {s['latency_p99_ms']:.2f} ms, "
                        f"max gap {s['max_gap_ms']:.0f} ms, {s['reloads']} reloads\n"
                    )
                    next_sample += interval_s
                time.sleep(0.05)
        finally:
            peer.close()  # type: ignore[no-untyped-call]
            daemon.request_stop()
            loop.join(5.0)
            stop.set()
            reader.join(2.0)
    return _report(out_dir, samples, minutes, reloads, switches, dict(checker.faults))


def _report(
    out_dir: Path,
    samples: list[dict[str, Any]],
    minutes: float,
    reloads: int,
    switches: int,
    faults: dict[str, int],
) -> dict[str, Any]:
    skip = max(1, len(samples) // WARMUP_SHARE) if len(samples) > 1 else 0
    warm = samples[skip:]
    rss = [s["rss_mb"] for s in warm]
    growth = (rss[-1] - rss[0]) if rss else 0.0
    data = {
        "minutes": minutes,
        "samples": samples,
        "reloads_requested": reloads,
        "zone_set_switches_requested": switches,
        "telegram_faults": faults,
        "rss_growth_after_warmup_mb": round(growth, 2),
        "threads_range": [min(s["threads"] for s in warm), max(s["threads"] for s in warm)]
        if warm
        else None,
        "fds_range": [min(s["fds"] for s in warm), max(s["fds"] for s in warm)] if warm else None,
        "max_gap_ms": max((s["max_gap_ms"] for s in samples), default=None),
        "goal_rss_growth_mb": RSS_GROWTH_GOAL_MB,
        "warmup_samples": skip,
        "rss_growth_from_first_sample_after_1_min_mb": round(
            samples[-1]["rss_mb"] - samples[min(1, len(samples) - 1)]["rss_mb"], 2
        )
        if samples
        else None,
        "flat": bool(warm)
        and growth < RSS_GROWTH_GOAL_MB
        and _spread(warm, "threads") <= 1
        and _spread(warm, "fds") <= 1,
    }
    rows = [
        [
            s["t_s"],
            s["rss_mb"],
            s["fds"],
            s["threads"],
            s["latency_p50_ms"],
            s["latency_p99_ms"],
            s["max_gap_ms"],
            s["reloads"],
        ]
        for s in samples
    ]
    print(
        table(
            ["t s", "RSS MB", "fds", "threads", "p50 ms", "p99 ms", "max gap ms", "reloads"], rows
        )
    )
    print(
        f"\nRSS growth after warm-up {growth:.2f} MB (goal < {RSS_GROWTH_GOAL_MB} MB); "
        f"threads {data['threads_range']}, fds {data['fds_range']}; "
        f"telegram faults {faults or 'none'}; flat: {data['flat']}"
    )
    write_json(out_dir / "soak.json", data)
    _plot(out_dir / "soak.png", samples)
    print(f"wrote {out_dir / 'soak.json'} and {out_dir / 'soak.png'}")
    return data


def _spread(samples: list[dict[str, Any]], key: str) -> int:
    """max - min of ``key`` (1 allows one descriptor or thread open during a reload)."""
    return int(max(s[key] for s in samples) - min(s[key] for s in samples))


def _plot(path: Path, samples: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s["t_s"] / 60.0 for s in samples]
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for ax, keys, label in (
        (axes[0], ["rss_mb"], "RSS (MB)"),
        (axes[1], ["fds", "threads"], "count"),
        (axes[2], ["latency_p50_ms", "latency_p99_ms"], "arrival -> telegram (ms)"),
        (axes[3], ["max_gap_ms"], "largest telegram gap (ms)"),
    ):
        for k in keys:
            ax.plot(t, [s[k] for s in samples], marker=".", label=k)
        ax.set_ylabel(label, fontsize=8)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1].set_xlabel("minutes")
    fig.suptitle("skelfuse soak: simulated cell, periodic reloads and zone-set switches")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)

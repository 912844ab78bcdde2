"""The latency benchmark: the daemon on a replay of the simulated cell (2 cameras, 30 Hz).

Measures, per observation, the time from its arrival in its camera queue to its
telegram's write() returning (telegrams replaced on a busy line have no write and are
counted apart) and to its Zenoh put returning; the line time of a telegram is reported
apart (a pty ignores the baud rate). CPU share of one core and resident memory are for
the whole daemon process on a replay source, so neither pose inference nor the
simulator's rendering is in them (the recording is rendered before the clock starts).
"""

from __future__ import annotations

import os
import resource
import select
import socket
import sys
import tempfile
import threading
import time
from io import StringIO
from pathlib import Path
from typing import Any

import numpy as np

from skelfuse.bench._report import table, write_json
from skelfuse.config import parse_config
from skelfuse.observation import observation_to_json
from skelfuse.outputs.serial_link import line_time_s
from skelfuse.service import Daemon
from skelfuse.sim.cell import SimCell, default_cameras, simulate
from skelfuse.sim.tasks import RATE_HZ, dynamic_task
from skelfuse.sources.composite import Playback

STAGES = ("queue", "push", "judge", "telegram", "outputs")
"""Per fused frame: arrival to the loop taking it, the push through the chain, the
judgement, the telegram built and offered, the Zenoh outputs (JSON and puts)."""


def _recording(path: Path, frames: int) -> int:
    seconds = frames / 57.0 + 4.0  # two 30 Hz cameras, 2 % of frames dropped
    cycles = max(1, int(seconds / 10.0) + 1)  # one 1-3-1 cycle per wrist lasts 10 s
    motion = dynamic_task(cycles, 0)
    motion = motion.window(0, min(motion.times.size, int(seconds * RATE_HZ)))
    cell = SimCell(cameras=tuple(default_cameras(2)))
    run = simulate(motion, cell, ["mediapipe_2d"], ["improved"])[("mediapipe_2d", "improved")]
    with path.open("w") as f:
        for obs in run.observations:
            f.write(observation_to_json(obs) + "\n")
    return len(run.observations)


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stats_ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1000.0
    if a.size == 0:
        return {"median_ms": float("nan"), "p99_ms": float("nan"), "n": 0}
    return {
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) per thread of this process, by name: a Python thread by
    its ``threading`` name, the others (Zenoh's runtime) by the name the OS knows; threads
    of one name summed."""
    names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        comm_end = stat.rindex(")")
        fields = stat[comm_end + 2 :].split()
        name = names.get(int(task.name)) or stat[stat.index("(") + 1 : comm_end]
        name = name.rstrip("0123456789-_") or name  # one entry per pool, not per worker
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def _thread_shares(
    before: dict[str, float], after: dict[str, float], wall: float
) -> dict[str, float]:
    """Share of one core per thread name over ``wall`` seconds, largest first."""
    shares = {k: (v - before.get(k, 0.0)) / wall for k, v in after.items()}
    return dict(sorted(shares.items(), key=lambda kv: -kv[1]))


def _rss_mb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def run(out_dir: Path, frames: int = 10_000, quick: bool = False) -> dict[str, Any]:
    n = 600 if quick else frames
    with tempfile.TemporaryDirectory() as tmp:
        rec = Path(tmp) / "replay.jsonl"
        sys.stderr.write(f"[latency] rendering a recording of {n} observations (not timed)\n")
        n_obs = _recording(rec, n)
        cams = [
            {
                "name": c.name,
                "to_world": c.to_world.tolist(),
                "source": "replay",
                "replay": str(rec),
            }
            for c in default_cameras(2)
        ]
        cfg = parse_config(
            {
                "cell": {"name": "bench"},
                "cameras": cams,
                "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
            },
            "latency-bench",
        )
        daemon = Daemon(cfg, playback=Playback(exit_at_end=True), status_out=StringIO())
        serial_lat: list[float] = []
        line_busy: list[bool] = []
        zenoh_lat: list[float] = []

        def written(tag: float, t: float, waited: bool) -> None:
            serial_lat.append(t - tag)
            line_busy.append(waited)

        daemon.serial.on_written = written
        daemon.on_published = lambda tag, t: zenoh_lat.append(t - tag)
        daemon.stages = []
        stop = threading.Event()

        def drain_pty() -> None:  # the PLC side: read everything so writes never block
            fd = os.open(daemon.serial.reader_path or "", os.O_RDONLY | os.O_NONBLOCK)
            try:  # blocks in select between telegrams, so its CPU share is negligible
                while not stop.is_set():
                    if select.select([fd], [], [], 0.1)[0]:
                        os.read(fd, 4096)
            finally:
                os.close(fd)

        threads_seen: dict[str, float] = {}

        def sample_threads() -> None:
            """Each thread's CPU so far, kept after it ends (the replay's ends first)."""
            for name, s in thread_cpu_s().items():
                threads_seen[name] = max(threads_seen.get(name, 0.0), s)

        def progress() -> None:
            ticks = 0
            while not stop.wait(1.0):
                sample_threads()
                ticks += 1
                if ticks % 5 == 0:
                    sys.stderr.write(
                        f"[latency] {daemon.fuser_frames}/{n_obs} observations fused\n"
                    )

        threads = [
            threading.Thread(target=drain_pty, name="bench plc reader", daemon=True),
            threading.Thread(target=progress, name="bench progress", daemon=True),
        ]
        for th in threads:
            th.start()
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        threads0 = thread_cpu_s()
        wall0 = time.monotonic()
        daemon.run()
        wall = time.monotonic() - wall0
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        sample_threads()
        by_thread = _thread_shares(threads0, threads_seen, wall)
        stop.set()
        rss = _rss_mb()
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    samples = daemon.stages or []
    stages = {name: _stats_ms([x[k] for x in samples]) for k, name in enumerate(STAGES)}
    results: dict[str, Any] = {
        "observations": daemon.fuser_frames,
        "telegrams_written": daemon.serial.sent,
        "telegrams_replaced": daemon.serial.replaced,
        "arrival_to_telegram_write": _stats_ms(serial_lat),
        "arrival_to_telegram_write_line_free": _stats_ms(
            [x for x, busy in zip(serial_lat, line_busy, strict=True) if not busy]
        ),
        "arrival_to_telegram_write_line_busy": _stats_ms(
            [x for x, busy in zip(serial_lat, line_busy, strict=True) if busy]
        ),
        "arrival_to_zenoh_put": _stats_ms(zenoh_lat),
        "stages": stages,
        "line_time_ms_115200": line_time_s(32, 115200) * 1000.0,
        "cpu_share_of_one_core": cpu / wall,
        "cpu_share_by_thread": by_thread,
        "resident_memory_mb": rss,
        "peak_resident_memory_mb": cpu1.ru_maxrss / 1024.0,
        "wall_s": wall,
    }
    rows = [
        [k, f"{v['median_ms']:.3f}", f"{v['p99_ms']:.3f}", v["n"]]
        for k, v in [*results.items(), *((f"  stage {s}", v) for s, v in stages.items())]
        if isinstance(v, dict) and "median_ms" in v
    ]
    print(table(["latency (ms)", "median", "p99", "n"], rows))
    print(
        f"line time of a telegram at 115200 baud: {results['line_time_ms_115200']:.2f} ms "
        f"(not included above)"
    )
    share = 100.0 * cpu / wall
    peak = cpu1.ru_maxrss / 1024.0
    print(
        f"CPU: {share:.1f} % of one core over {wall:.0f} s; "
        f"memory: {rss:.0f} MB resident (peak {peak:.0f} MB)"
    )
    print(
        "CPU by thread: "
        + ", ".join(f"{k} {100.0 * v:.1f} %" for k, v in by_thread.items() if v >= 0.001)
    )
    write_json(out_dir / "latency.json", results)
    print(f"\nwrote {out_dir / 'latency.json'}")
    return results

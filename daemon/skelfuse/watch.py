"""``skelfuse watch``: subscribe to a cell's Zenoh keys and show them live with their rates."""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter
from typing import Any, TextIO

import zenoh

from skelfuse.config import CellConfig
from skelfuse.wire import session_config


def _summary(key: str, payload: str) -> str:
    try:
        msg: dict[str, Any] = json.loads(payload)
    except json.JSONDecodeError:
        return f"{key}: not JSON ({len(payload)} bytes)"
    if key.endswith("/skeleton"):
        people = []
        for p in msg.get("persons") or []:
            w = p.get("joints", {}).get("left_wrist")
            wrist = "-" if w is None else "[" + ", ".join(f"{x:.2f}" for x in w) + "]"
            people.append(
                f"person {p.get('id')} {p.get('state')} valid {p.get('valid')} left wrist {wrist}"
            )
        return f"skeleton seq {msg.get('seq')}: " + ("; ".join(people) or "nobody")
    if key.endswith("/status"):
        return f"status {msg.get('state')} ({msg.get('reason')}) serial {msg.get('serial')}"
    return f"{key}: {payload[:80]}"


def watch(cfg: CellConfig, seconds: float, out: TextIO = sys.stdout) -> int:
    """Print the newest message of each key and its rate, once a second."""
    conf = session_config(cfg.zenoh, listen=False)  # connects to the daemon's endpoints
    lock = threading.Lock()
    counts: Counter[str] = Counter()
    latest: dict[str, str] = {}

    def on_sample(sample: Any) -> None:  # hand over only: no Zenoh call, no blocking here
        key = str(sample.key_expr)
        text = sample.payload.to_string()
        with lock:
            counts[key] += 1
            latest[key] = text

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"skelfuse/{cfg.name}/**", on_sample)
        start = last = time.monotonic()
        seen: Counter[str] = Counter()
        while seconds <= 0 or time.monotonic() - start < seconds:
            time.sleep(0.2)
            now = time.monotonic()
            if now - last < 1.0:
                continue
            with lock:
                snapshot = dict(latest)
                rates = {k: (counts[k] - seen[k]) / (now - last) for k in counts}
                seen = Counter(counts)
            last = now
            if not snapshot:
                out.write("no messages yet\n")
            for key in sorted(snapshot):
                out.write(f"{rates.get(key, 0.0):6.1f}/s  {_summary(key, snapshot[key])}\n")
            out.flush()
        sub.undeclare()  # type: ignore[no-untyped-call]
    return 0

"""``skelfuse command zone-set NAME`` / ``skelfuse command reset ZONE``: the operator's tool.

Signs the command with the cell's ``[safety] command_secret_file`` (or ``--secret-file``),
puts it, then waits up to 3 s for the daemon's status whose ``last_command`` is this one
(kind, name and ``t``). Exit codes: 0 taken, 1 refused (the reason printed), 2 bad input,
3 no matching status within the wait.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import zenoh

from skelfuse.config import CellConfig
from skelfuse.credentials import read_secret_file
from skelfuse.errors import FatalError
from skelfuse.jsonin import PayloadError, load_json
from skelfuse.safety.commands import signed_command
from skelfuse.wire import reset_key, session_config, status_key, zone_set_key

EXIT_TAKEN, EXIT_REFUSED, EXIT_NO_ANSWER = 0, 1, 3
WAIT_S = 3.0


def send(
    cfg: CellConfig,
    kind: str,
    name: str,
    secret_file: Path | None = None,
    wait_s: float = WAIT_S,
    out: TextIO = sys.stdout,
) -> int:
    path = secret_file or cfg.safety.secret_file
    if path is None:
        raise FatalError("no [safety] command_secret_file in the config and no --secret-file")
    key = "--secret-file" if secret_file else "safety.command_secret_file"
    secret = read_secret_file(path, key)[0]
    payload = signed_command(secret, kind, cfg.name, name, time.time())
    key = zone_set_key(cfg.name) if kind == "zone-set" else reset_key(cfg.name)
    with zenoh.open(session_config(cfg.zenoh, listen=False)) as session:
        sub = session.declare_subscriber(status_key(cfg.name), zenoh.handlers.FifoChannel(64))
        time.sleep(0.3)  # let the subscription reach the daemon before the command does
        session.put(key, json.dumps(payload), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            last = _last_command(sample.payload.to_bytes())
            if last is None or (last.get("kind"), last.get("name")) != (kind, name):
                continue
            if not isinstance(last.get("t"), int | float) or abs(last["t"] - payload["t"]) > 1e-3:
                continue  # an earlier command's outcome
            if last.get("accepted") is True:
                out.write(f"{kind} {name}: taken\n")
                return EXIT_TAKEN
            out.write(f"{kind} {name}: refused ({last.get('reason')})\n")
            return EXIT_REFUSED
    out.write(f"{kind} {name}: no answer from the daemon within {wait_s:.0f} s\n")
    return EXIT_NO_ANSWER


def _last_command(payload: bytes) -> dict[str, Any] | None:
    try:
        status = load_json(payload, "status", 1 << 20)
    except PayloadError:
        return None
    last = status.get("last_command") if isinstance(status, dict) else None
    return last if isinstance(last, dict) else None

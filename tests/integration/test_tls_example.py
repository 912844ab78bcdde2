"""The TLS example cell (``config/tls-cell.toml``, ``config/tls-node.toml``) run as
docs/security.md walks through it: keys init, the daemon, the camera node, the operator's
command; and what the fusion router's access control and the signatures stop."""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from daemon_process import ROOT, Daemon, camera_node
from test_command import _command
from test_view import View, _scenes, _session, _zone_states_told

from skelfuse.bench.latency import free_port
from skelfuse.safety.commands import signed_command
from skelfuse.safety.states import SafetyState as S


def test_the_tls_example_cell_walk_through(tmp_path: Path):
    for name in ("tls-cell.toml", "tls-node.toml"):
        shutil.copy(ROOT / "config" / name, tmp_path / name)
    port = free_port()
    init = subprocess.run(
        [
            sys.executable,
            "-m",
            "skelfuse",
            "keys",
            "init",
            "--cell",
            "sim",
            "--out",
            str(tmp_path / "keys"),
            "--listen",
            f"tls/127.0.0.1:{port}",
            "--node",
            "box1=left,right",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert init.returncode == 0, init.stderr
    secret = (tmp_path / "keys" / "command.key").read_text().strip().encode()
    cell = tmp_path / "tls-cell.toml"
    d = Daemon(tmp_path, config=cell)
    node = camera_node(tmp_path / "tls-node.toml")
    operator = zenoh.open(zenoh.Config.from_file(str(tmp_path / "keys" / "operator.json5")))
    viewer = zenoh.open(zenoh.Config.from_file(str(tmp_path / "keys" / "viewer.json5")))
    skeletons = viewer.declare_subscriber("skelfuse/sim/skeleton", zenoh.handlers.RingChannel(10))
    try:
        assert d.pump_until(lambda: any(t.state is S.STOP for t in d.telegrams), 30)
        # a stolen viewer certificate, even with a correctly signed switch: dropped by the ACL
        viewer.put(
            "skelfuse/sim/zone-set",
            json.dumps(signed_command(secret, "zone-set", "sim", "idle", time.time())),
        )
        operator.put("skelfuse/sim/zone-set", "idle")  # the operator's, unsigned: refused
        d.pump(0.3)
        operator.put(
            "skelfuse/sim/zone-set",
            json.dumps(
                signed_command(secret, "zone-set", "cell8", "idle", time.time()) | {"cell": "cell8"}
            ),
        )
        d.pump(1.0)
        still_run = d.telegrams[-1].zone_set
        ok = _command(
            cell,
            "zone-set",
            "idle",
            "--zenoh-config",
            str(tmp_path / "keys" / "operator.json5"),
            d=d,
        )
        d.pump(1.0)
        got_skeleton = skeletons.try_recv() is not None
        # the 3D view as the viewer identity: it receives the zone states through the ACL
        view = View(cell, "--zenoh-config", str(tmp_path / "keys" / "viewer.json5"))
        try:
            _, _, shown = asyncio.run(
                _session(view.url, 30.0, lambda got: any(map(_zone_states_told, _scenes(got))))
            )
        finally:
            view_code, view_err = view.stop()
    finally:
        for s in (viewer, operator):
            s.close()
        node.terminate()
        node.communicate(timeout=10)
        code, _ = d.stop()
    assert code == 0
    assert got_skeleton, "a viewer receives the skeletons"
    assert view_code == 0, view_err
    assert any(map(_zone_states_told, _scenes(shown))), "the view shows the daemon's zone states"
    assert still_run == 0
    assert "switch to 'idle': unsigned" in d.stderr
    assert "other-cell" in d.stderr
    assert still_run == 0  # the viewer's signed switch never reached the daemon
    assert d.stderr.count("switch to 'idle'") == 2  # the unsigned one, the other cell's
    assert d.stderr.count("zone set is now 'idle'") == 1  # the tool's
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert d.telegrams[-3].zone_set == 1

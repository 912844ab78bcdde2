"""``skelfuse keys``: real certificates, real mutual TLS and access control on loopback.
The fusion box is the router, every other identity a client through it."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import zenoh
from cryptography import x509
from daemon_process import CONFIG, Daemon, camera_node
from test_command import _command
from test_daemon_ops import ZONES

from skelfuse import keys
from skelfuse.bench.latency import free_port
from skelfuse.safety.states import SafetyState


def _skelfuse(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skelfuse", *args], capture_output=True, text=True, timeout=60
    )


def test_keys_init_writes_a_cell_and_keys_add_extends_it(tmp_path: Path):
    out = tmp_path / "keys"
    r = _skelfuse(
        "keys",
        "init",
        "--cell",
        "c7",
        "--out",
        str(out),
        "--listen",
        "tls/0.0.0.0:7500",
        "--node",
        "box1=left,right",
        "--days",
        "30",
    )
    assert r.returncode == 0, r.stderr
    names = {"fusion", "box1", "operator", "robot", "viewer"}
    for n in names:
        assert (out / f"{n}.pem").is_file()
        assert stat.S_IMODE((out / f"{n}.key").stat().st_mode) == 0o600
        zenoh.Config.from_file(str(out / f"{n}.json5"))  # Zenoh accepts every one
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600
    assert len((out / "command.key").read_text().strip()) == 64
    fusion = x509.load_pem_x509_certificate((out / "fusion.pem").read_bytes())
    sans = fusion.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in sans.get_values_for_type(x509.DNSName)
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    left = fusion.not_valid_after_utc - fusion.not_valid_before_utc
    assert 29 < left.days <= 30
    viewer = json.loads((out / "viewer.json5").read_text().split("\n", 1)[1])
    # localhost resolves to ::1 first on Debian and the TLS link dials only that: an IP
    assert viewer["connect"]["endpoints"] == ["tls/127.0.0.1:7500"]
    assert viewer["mode"] == "client"
    assert viewer["transport"]["link"]["tls"]["enable_mtls"] is True
    # a folder that is not empty is never touched
    again = _skelfuse("keys", "init", "--cell", "c7", "--out", str(out))
    assert again.returncode == 2
    assert "not empty" in again.stderr
    # one more operator: the fusion router's ACL knows it
    r = _skelfuse("keys", "add", "op2", "--ca", str(out), "--role", "operator")
    assert r.returncode == 0, r.stderr
    acl = json.loads((out / "fusion.json5").read_text().split("\n", 1)[1])["access_control"]
    assert {"id": "op2", "cert_common_names": ["op2"]} in acl["subjects"]
    ops = next(p for p in acl["policies"] if p["id"] == "operator")
    assert sorted(ops["subjects"]) == ["op2", "operator"]
    assert keys.load(out).identities["op2"] == "operator"


def test_a_tls_cell_routes_through_the_fusion_box_and_its_acl_decides(tmp_path: Path):
    port = free_port()
    out = tmp_path / "keys"
    keys.init("sim", out, listen=f"tls/127.0.0.1:{port}", nodes={"box1": ["left", "right"]})
    fusion_cfg = tmp_path / "fusion.toml"
    fusion_cfg.write_text(CONFIG.read_text().replace('source = "sim"', 'source = "zenoh"'))
    node_cfg = tmp_path / "node.toml"
    node_cfg.write_text(CONFIG.read_text() + '\n[daemon]\nnode = "box1"\n')
    d = Daemon(tmp_path, "--zenoh-config", str(out / "fusion.json5"), config=fusion_cfg)
    node = camera_node(node_cfg, "--zenoh-config", str(out / "box1.json5"))
    bare = zenoh.Config()  # TLS to the right CA, but no certificate of its own
    bare.insert_json5("mode", '"client"')
    bare.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    bare.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(out / "ca.pem")))
    bare.insert_json5("connect/timeout_ms", "2000")
    sessions = []
    got: dict[str, list[str]] = {"viewer": [], "bare": []}
    try:
        d.pump(2.0)
        viewer = zenoh.open(zenoh.Config.from_file(str(out / "viewer.json5")))
        operator = zenoh.open(zenoh.Config.from_file(str(out / "operator.json5")))
        sessions += [viewer, operator]
        try:
            stranger = zenoh.open(bare)
            sessions.append(stranger)
            sub_bare = stranger.declare_subscriber(
                "skelfuse/sim/**", zenoh.handlers.FifoChannel(10_000)
            )
        except zenoh.ZError:
            sub_bare = None  # refused at open: receives nothing either
        sub = viewer.declare_subscriber("skelfuse/sim/**", zenoh.handlers.FifoChannel(10_000))
        assert d.pump_until(lambda: any(t.state is SafetyState.CLEAR for t in d.telegrams), 30)
        viewer.put("skelfuse/sim/zone-set", "from-the-viewer")  # dropped by the ACL
        operator.put("skelfuse/sim/zone-set", "from-the-operator")  # arrives (and is refused)
        d.pump(2.0)
        while (s := sub.try_recv()) is not None:
            got["viewer"].append(str(s.key_expr))
        while sub_bare is not None and (s := sub_bare.try_recv()) is not None:
            got["bare"].append(str(s.key_expr))
    finally:
        for s in sessions:
            s.close()
        node.terminate()
        node.communicate(timeout=10)
        code, _ = d.stop()
    assert code == 0
    assert "skelfuse/sim/skeleton" in got["viewer"]
    assert "skelfuse/sim/camera/left/observation" in got["viewer"]  # a node's, via fusion
    assert got["bare"] == []
    assert "switch to 'from-the-operator'" in d.stderr
    assert "from-the-viewer" not in d.stderr


def test_a_tls_cell_from_keys_init_to_an_operator_command_under_systemd_credentials(
    tmp_path: Path,
):
    """docs/security.md's walk-through: keys init, keys install (secrets then handed over
    as systemd does: only in $CREDENTIALS_DIRECTORY), the daemon, a camera node, a signed
    zone-set switch by the operator; then a private key left readable is refused at start."""
    port = free_port()
    folder = tmp_path / "keys"
    r = _skelfuse(
        "keys",
        "init",
        "--cell",
        "sim",
        "--out",
        str(folder),
        "--listen",
        f"tls/127.0.0.1:{port}",
        "--node",
        "box1=left,right",
    )
    assert r.returncode == 0, r.stderr
    root = tmp_path / "root"  # a scratch root: the configs name /etc/skelfuse/keys
    r = _skelfuse("keys", "install", str(folder), "--root", str(root))
    assert r.returncode == 0, r.stderr
    etc = root / "etc/skelfuse/keys"
    assert stat.S_IMODE((etc / "fusion.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((etc / "fusion.pem").stat().st_mode) == 0o644
    assert not (etc / "ca.key").exists()
    assert not (etc / "operator.key").exists()
    drop_in = (root / keys.DROP_IN).read_text()
    assert "LoadCredential=fusion.key:/etc/skelfuse/keys/fusion.key" in drop_in
    assert "LoadCredential=command.key:/etc/skelfuse/keys/command.key" in drop_in
    assert '"/etc/skelfuse/keys/fusion.key"' in (etc / "fusion.json5").read_text()
    creds = tmp_path / "credentials"  # what systemd makes of the drop-in (and more: the
    creds.mkdir()  # scratch root's files are not where the configs say)
    for name in ("fusion.key", "command.key", "fusion.pem", "ca.pem"):
        (etc / name).rename(creds / name)
        os.chmod(creds / name, 0o400)
    zones = ZONES.replace(
        'reset_secret_file = "reset.key"', 'command_secret_file = "/etc/skelfuse/keys/command.key"'
    )
    zones = zones.replace("restart_interlock = true", "")
    fusion_cfg = tmp_path / "fusion.toml"
    fusion_cfg.write_text(
        CONFIG.read_text().replace('source = "sim"', 'source = "zenoh"\nnode = "box1"')
        + zones
        + f'\n[zenoh]\nconfig = "{etc / "fusion.json5"}"\n'
    )
    node_cfg = tmp_path / "node.toml"
    node_cfg.write_text(CONFIG.read_text() + '\n[daemon]\nnode = "box1"\n')
    env = dict(os.environ, CREDENTIALS_DIRECTORY=str(creds))
    d = Daemon(tmp_path, config=fusion_cfg, env=env)
    node = camera_node(node_cfg, "--zenoh-config", str(folder / "box1.json5"))
    try:
        assert d.pump_until(lambda: any(t.cameras_ok == 2 for t in d.telegrams), 30)
        ok = _command(
            fusion_cfg,
            "zone-set",
            "idle",
            "--zenoh-config",
            str(folder / "operator.json5"),
            "--secret-file",
            str(folder / "command.key"),
            d=d,
        )
        d.pump(1.0)
    finally:
        node.terminate()
        node.communicate(timeout=10)
        code, _ = d.stop()
    assert code == 0
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert d.telegrams[-5].zone_set == 1
    # a private key its group or others may read: refused at start, exit 2, file and mode
    os.chmod(creds / "fusion.key", 0o644)
    run = subprocess.run(
        [sys.executable, "-m", "skelfuse", "run", "--config", str(fusion_cfg)],
        capture_output=True,
        text=True,
        timeout=30,
        env=env,
    )
    assert run.returncode == 2
    assert f"{creds / 'fusion.key'} is readable by others (mode 0644)" in run.stderr

"""``skelfuse keys init`` and ``keys add``: a cell's CA, one certificate per identity, a
complete Zenoh config per identity (mutual TLS, access control) and the command secret.

Topology: the fusion box is a Zenoh **router** listening on TLS; every other identity
(camera nodes, the operator's tool, the robot's bridge, viewers) is a **client** that
connects to it, so every message routes through the fusion box (Zenoh 1.x peers do not
relay for others) and its access control, default deny, decides who may put what:

- a node puts only its own cameras' ``observation`` keys and its own ``node/<name>/**``
  keys (status, liveliness, the clock queryable and its replies);
- ``robot`` puts only ``robot/state``; ``operator`` only ``zone-set`` and ``reset``;
- every identity may subscribe to the cell's keys (and receive what is put there).

Certificates: EC P-256, SHA-256, CN = the identity's name, valid ``--days`` (10 years by
default); the fusion certificate carries every ``--host`` as a DNS or IP SAN (the name a
client dials must be one of them). Every ``.key`` file is written with mode 0600.
``cell.json`` records what ``keys add`` needs to extend the ACL later.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from skelfuse.errors import FatalError

ROLES = ("node", "operator", "robot", "viewer")
FIXED = ("operator", "robot", "viewer")
"""Identities made by ``keys init`` besides ``fusion`` and the nodes."""
DEFAULT_DAYS = 3650
DEFAULT_LISTEN = "tls/0.0.0.0:7447"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
MANIFEST = "cell.json"


@dataclass
class CellKeys:
    """What a key folder holds (``cell.json``)."""

    cell: str
    listen: str
    connect: str
    hosts: list[str]
    identities: dict[str, str] = field(default_factory=dict)
    """name -> role (``fusion``, ``node``, ``operator``, ``robot``, ``viewer``)."""
    cameras: dict[str, list[str]] = field(default_factory=dict)
    """node name -> its cameras."""


def default_connect(listen: str, hosts: list[str]) -> str:
    """``tls/<host>:<port of listen>``: the first ``--host`` that is an IP address, else the
    first one. (On stock Debian ``localhost`` resolves to ::1 first and Zenoh's TLS link
    dials only the first address, which an IPv4 listener never answers.)"""
    port = listen.rsplit(":", 1)[-1]
    ips = [h for h in hosts if _is_ip(h)]
    host = ips[0] if ips else hosts[0]
    if ":" in host:  # an IPv6 literal
        host = f"[{host}]"
    return f"tls/{host}:{port}"


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


# --- files -------------------------------------------------------------------------------
def _create(path: Path, data: bytes, mode: int = 0o600) -> None:
    """A new file (never one that exists) with ``mode`` from the start: a key is never
    readable by others, not even for an instant, whatever the umask."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    _create(
        path,
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        ),
    )


def _write_secret(path: Path, text: str) -> None:
    _create(path, (text + "\n").encode())


def _load_ca(folder: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as e:
        raise FatalError(f"{folder}: no readable cell CA (ca.pem, ca.key): {e}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise FatalError(f"{folder / 'ca.key'}: expected an EC private key")
    return cert, key


# --- certificates ------------------------------------------------------------------------
def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _certificate(
    subject: x509.Name, issuer: x509.Name, key: ec.EllipticCurvePublicKey, days: int, ca: bool
) -> x509.CertificateBuilder:
    """What a cell CA and an identity certificate share: names, key, serial, validity
    (from 5 minutes ago, for clocks a little behind), the basic constraints and the key
    usage: both sign (TLS handshakes), only a CA also signs certificates and CRLs."""
    now = _now()
    return (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer)
        .public_key(key)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=ca,
                crl_sign=ca,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
    )


def make_ca(cell: str, days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"skelfuse cell {cell} CA")])
    cert = (
        _certificate(name, name, key.public_key(), days, ca=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def make_identity(
    name: str,
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    days: int,
    hosts: list[str] | None = None,
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A certificate with CN ``name`` signed by the cell CA; ``hosts`` as SANs (the fusion
    box: the names and addresses clients dial), else the name itself."""
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = []
    for h in hosts or [name]:
        if _is_ip(h):
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        else:
            sans.append(x509.DNSName(h))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    cert = (
        _certificate(subject, ca.subject, key.public_key(), days, ca=False)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return cert, key


# --- Zenoh configs -----------------------------------------------------------------------
def _tls(folder: Path, name: str, listen: bool) -> dict[str, Any]:
    pem, key = str((folder / f"{name}.pem").resolve()), str((folder / f"{name}.key").resolve())
    tls: dict[str, Any] = {
        "root_ca_certificate": str((folder / "ca.pem").resolve()),
        "enable_mtls": True,
        "connect_private_key": key,
        "connect_certificate": pem,
        "verify_name_on_connect": True,
    }
    if listen:
        tls |= {"listen_private_key": key, "listen_certificate": pem}
    return tls


_SCOUTING_OFF = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
_RECEIVE = ["put", "delete", "reply"]
_SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]


def access_control(keys: CellKeys) -> dict[str, Any]:
    """The fusion router's ACL, default deny (see the module docstring)."""
    base = f"skelfuse/{keys.cell}"
    rules: list[dict[str, Any]] = [
        {
            "id": "subscribe",
            "messages": _SUBSCRIBE,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{base}/**"],
        },
        # egress declare_subscriber too: a client's publisher sends only while it knows of a
        # matching subscriber (write-side filtering), so the router must tell it of its own
        {
            "id": "receive",
            "messages": [*_RECEIVE, "liveliness_token", "declare_subscriber"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [f"{base}/**"],
        },
        {
            "id": "operator-put",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{base}/zone-set", f"{base}/reset"],
        },
        {
            "id": "robot-put",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [f"{base}/robot/state"],
        },
    ]
    subjects: list[dict[str, Any]] = [
        {"id": name, "cert_common_names": [name]}
        for name in sorted(keys.identities)
        if name != "fusion"
    ]
    everyone = [s["id"] for s in subjects]
    policies: list[dict[str, Any]] = [
        {"id": "everyone-subscribes", "rules": ["subscribe", "receive"], "subjects": everyone},
        {
            "id": "operator",
            "rules": ["operator-put"],
            "subjects": [n for n, r in keys.identities.items() if r == "operator"],
        },
        {
            "id": "robot",
            "rules": ["robot-put"],
            "subjects": [n for n, r in keys.identities.items() if r == "robot"],
        },
    ]
    for node in sorted(n for n, r in keys.identities.items() if r == "node"):
        cams = keys.cameras.get(node, [])
        rules.append(
            {
                "id": f"node-{node}",
                "messages": ["put", "declare_queryable", "reply", "liveliness_token"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"{base}/camera/{c}/observation" for c in cams]
                + [f"{base}/node/{node}/**"],
            }
        )
        rules.append(
            {
                "id": f"node-{node}-clock",
                "messages": ["query"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [f"{base}/node/{node}/clock"],
            }
        )
        policies.append(
            {
                "id": f"node-{node}",
                "rules": [f"node-{node}", f"node-{node}-clock"],
                "subjects": [node],
            }
        )
    policies = [p for p in policies if p["subjects"]]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def zenoh_config(keys: CellKeys, folder: Path, name: str) -> dict[str, Any]:
    """The complete Zenoh config of identity ``name`` (absolute paths)."""
    if keys.identities[name] == "fusion":
        return {
            "mode": "router",
            "listen": {"endpoints": [keys.listen]},
            "scouting": _SCOUTING_OFF,
            "transport": {"link": {"tls": _tls(folder, name, listen=True)}},
            "access_control": access_control(keys),
        }
    return {
        "mode": "client",
        "connect": {"endpoints": [keys.connect]},
        "scouting": _SCOUTING_OFF,
        "transport": {"link": {"tls": _tls(folder, name, listen=False)}},
    }


def _write_config(keys: CellKeys, folder: Path, name: str) -> None:
    header = (
        f"// skelfuse cell {keys.cell}: the Zenoh config of {name!r} "
        f"({keys.identities[name]}), written by skelfuse keys\n"
    )
    text = header + json.dumps(zenoh_config(keys, folder, name), indent=2) + "\n"
    (folder / f"{name}.json5").write_text(text)


def _save(keys: CellKeys, folder: Path) -> None:
    data = {
        "cell": keys.cell,
        "listen": keys.listen,
        "connect": keys.connect,
        "hosts": keys.hosts,
        "identities": keys.identities,
        "cameras": keys.cameras,
    }
    (folder / MANIFEST).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def _identity(
    keys: CellKeys,
    folder: Path,
    name: str,
    role: str,
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    days: int,
) -> list[Path]:
    keys.identities[name] = role
    cert, key = make_identity(name, ca, ca_key, days, keys.hosts if role == "fusion" else None)
    (folder / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(folder / f"{name}.key", key)
    return [folder / f"{name}.pem", folder / f"{name}.key"]


def _check_name(name: str) -> None:
    ok = name and all(c.isalnum() or c in "-_" for c in name) and len(name) <= 64
    if not ok or name in ("ca", "command", "cell"):
        raise FatalError(
            f"identity {name!r}: expected letters, digits, '-' or '_' (at most 64),"
            " and not 'ca', 'command' or 'cell'"
        )


def init(
    cell: str,
    out: Path,
    listen: str = DEFAULT_LISTEN,
    connect: str | None = None,
    hosts: list[str] | None = None,
    nodes: dict[str, list[str]] | None = None,
    days: int = DEFAULT_DAYS,
) -> list[Path]:
    """``skelfuse keys init``: every file a cell needs, in a new (or empty) folder ``out``."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FatalError(f"{out}: exists and is not empty; keys init never touches it")
    if days <= 0:
        raise FatalError(f"--days: expected a positive number of days, got {days}")
    hosts = list(hosts or DEFAULT_HOSTS)
    nodes = dict(nodes or {})
    for name in ["fusion", *nodes]:
        _check_name(name)
    clash = set(nodes) & {"fusion", *FIXED}
    if clash:
        raise FatalError(f"--node {', '.join(sorted(clash))}: a node may not take a role's name")
    out.mkdir(parents=True, exist_ok=True)
    keys = CellKeys(
        cell,
        listen,
        connect or default_connect(listen, hosts),
        hosts,
        cameras={n: list(c) for n, c in nodes.items()},
    )
    ca, ca_key = make_ca(cell, days)
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_key(out / "ca.key", ca_key)
    written = [out / "ca.pem", out / "ca.key"]
    plan = [("fusion", "fusion"), *((n, "node") for n in nodes), *((r, r) for r in FIXED)]
    for name, role in plan:
        written += _identity(keys, out, name, role, ca, ca_key, days)
    for name in keys.identities:
        _write_config(keys, out, name)
        written.append(out / f"{name}.json5")
    _write_secret(out / "command.key", secrets.token_hex(32))
    written.append(out / "command.key")
    _save(keys, out)
    return [*written, out / MANIFEST]


def load(folder: Path) -> CellKeys:
    try:
        data = json.loads((folder / MANIFEST).read_text())
        return CellKeys(
            str(data["cell"]),
            str(data["listen"]),
            str(data["connect"]),
            list(data["hosts"]),
            dict(data["identities"]),
            {k: list(v) for k, v in data.get("cameras", {}).items()},
        )
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise FatalError(f"{folder / MANIFEST}: not a skelfuse key folder ({e})") from None


def add(
    folder: Path, name: str, role: str, cameras: list[str] | None = None, days: int = DEFAULT_DAYS
) -> list[Path]:
    """``skelfuse keys add``: one more identity, and ``fusion.json5``'s ACL rewritten."""
    if role not in ROLES:
        raise FatalError(f"--role: expected one of {', '.join(ROLES)}, got {role!r}")
    _check_name(name)
    keys = load(folder)
    if name in keys.identities:
        raise FatalError(f"identity {name!r} exists in {folder}; remove its files first")
    if role == "node":
        keys.cameras[name] = list(cameras or [])
    elif cameras:
        raise FatalError("--cameras: only for --role node")
    ca, ca_key = _load_ca(folder)
    written = _identity(keys, folder, name, role, ca, ca_key, days)
    _write_config(keys, folder, name)
    _write_config(keys, folder, "fusion")  # the ACL now knows the new identity
    _save(keys, folder)
    return [*written, folder / f"{name}.json5", folder / "fusion.json5", folder / MANIFEST]


# --- install -----------------------------------------------------------------------------
DROP_IN = Path("etc/systemd/system/skelfuse.service.d/keys.conf")
"""The unit drop-in ``keys install`` writes (relative to the root)."""


def _place(src: bytes, dest: Path, mode: int) -> None:
    """Write or replace ``dest`` with ``mode`` from the start (see ``_create``), owned by
    root when installing as root."""
    tmp = dest.with_name(f".{dest.name}.new")
    tmp.unlink(missing_ok=True)
    _create(tmp, src, mode)
    if os.geteuid() == 0:
        os.chown(tmp, 0, 0)
    tmp.replace(dest)


def install(folder: Path, name: str, to: Path, root: Path | None = None) -> list[Path]:
    """``skelfuse keys install`` (``make install KEYS=DIR``): identity ``name``'s files from
    the key folder into ``to`` (under ``root``, a scratch root, when given), its Zenoh
    config rewritten for ``to``, and a unit drop-in with ``LoadCredential=`` for each
    secret: the keys stay root's (0600), systemd hands the service its own copies.

    Installed: ``ca.pem``, ``NAME.pem``, ``NAME.key``, ``NAME.json5`` and, for the fusion
    box and operators, ``command.key``. Never ``ca.key``, nor anyone else's key.
    """
    keys = load(folder)
    role = keys.identities.get(name)
    if role is None:
        raise FatalError(
            f"--identity {name!r}: not in {folder / MANIFEST} (one of "
            f"{', '.join(sorted(keys.identities))})"
        )
    if not to.is_absolute():
        raise FatalError(f"--to {to}: expected an absolute path (the configs name it)")
    base = root if root is not None else Path("/")
    target = base / to.relative_to("/")
    target.mkdir(parents=True, exist_ok=True)
    os.chmod(target, 0o755)
    public = ["ca.pem", f"{name}.pem"]
    secret = [f"{name}.key"] + (["command.key"] if role in ("fusion", "operator") else [])
    written = []
    for file in [*public, *secret]:
        try:
            data = (folder / file).read_bytes()
        except OSError as e:
            raise FatalError(f"{folder / file}: {e.strerror or e}") from None
        _place(data, target / file, 0o600 if file in secret else 0o644)
        written.append(target / file)
    header = (
        f"// skelfuse cell {keys.cell}: the Zenoh config of {name!r} ({role}), "
        f"installed by skelfuse keys install\n"
    )
    config = header + json.dumps(zenoh_config(keys, to, name), indent=2) + "\n"
    _place(config.encode(), target / f"{name}.json5", 0o644)
    written.append(target / f"{name}.json5")
    drop_in = base / DROP_IN
    drop_in.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"LoadCredential={file}:{to / file}" for file in secret]
    text = (
        "# written by skelfuse keys install: the secrets of identity "
        f"{name!r}, handed to the service\n# by systemd (they stay root's, mode 0600).\n"
        "[Service]\n" + "\n".join(lines) + "\n"
    )
    _place(text.encode(), drop_in, 0o644)
    return [*written, drop_in]

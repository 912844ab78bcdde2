"""Secret files on disk: who may read them, and where systemd has put them.

A secret file (the command secret, the robot's secret, a TLS private key) that its group or
others may read is refused, as ssh refuses such a key: the message names the file and its
mode. Under systemd, ``make install KEYS=DIR`` leaves the keys readable by root only and
hands them to the service with ``LoadCredential=NAME:PATH``; systemd copies each into
``$CREDENTIALS_DIRECTORY/NAME`` (the file's own name), readable by the service alone. Every
secret path of the configs is looked up there first, so the same configs work under
systemd and outside it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import zenoh

CREDENTIALS_ENV = "CREDENTIALS_DIRECTORY"
TLS_KEY_FIELDS = ("transport/link/tls/listen_private_key", "transport/link/tls/connect_private_key")
"""The Zenoh config's private keys (checked for their mode)."""
TLS_FILE_FIELDS = (
    *TLS_KEY_FIELDS,
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_certificate",
)
"""Every file the Zenoh config names (each may be a credential too)."""


def located(path: Path) -> Path:
    """Where to read ``path``: systemd's copy in ``$CREDENTIALS_DIRECTORY`` (by the file's
    name) when the service was given one, else ``path`` itself."""
    folder = os.environ.get(CREDENTIALS_ENV)
    if folder:
        copy = Path(folder) / path.name
        if copy.is_file():
            return copy
    return path


def private_problem(path: Path) -> str | None:
    """Why ``path`` is no private file (missing, or readable by its group or others), or
    None. Call it with the :func:`located` path."""
    try:
        mode = path.stat().st_mode & 0o777
    except OSError as e:
        return f"{path}: cannot be read ({e.strerror or e})"
    if mode & 0o077:
        return f"{path} is readable by others (mode {mode:04o}); expected 0600 (chmod 600 {path})"
    return None


def read_secret_file(path: Path, key: str, strict: bool = True) -> tuple[bytes, str | None]:
    """The HMAC secret of ``path`` (its bytes, surrounding white space stripped, at least 16;
    systemd's credential copy where there is one) and why others may read it (None:
    private). FatalError naming ``key`` when unreadable, short, or (``strict``) readable
    by others."""
    from skelfuse.errors import FatalError

    where = located(path)
    try:
        secret = where.read_bytes().strip()
    except OSError as e:
        raise FatalError(f"{key}: {where}: {e.strerror or e}") from None
    if len(secret) < 16:
        raise FatalError(f"{key}: {where}: the secret must be at least 16 bytes, got {len(secret)}")
    readable = private_problem(where)
    if readable is not None and strict:
        raise FatalError(f"{key}: {readable}")
    return secret, readable


def zenoh_file_fields(conf: Any) -> dict[str, Path]:
    """The TLS files a loaded ``zenoh.Config`` names, by field (unset ones left out)."""
    out: dict[str, Path] = {}
    for f in TLS_FILE_FIELDS:
        value = json.loads(conf.get_json(f))
        if isinstance(value, str) and value:
            out[f] = Path(value)
    return out


def zenoh_keys_problem(conf: Any, source: Path) -> str | None:
    """Why the private keys a Zenoh config names cannot be used (first problem), or None."""
    for f, path in zenoh_file_fields(conf).items():
        if f in TLS_KEY_FIELDS:
            why = private_problem(located(path))
            if why is not None:
                return f"{source}: {f.rsplit('/', 1)[1]}: {why}"
    return None


def load_zenoh_config(source: Path) -> zenoh.Config:
    """The Zenoh JSON5 file ``source``, with every TLS file it names read from systemd's
    credentials where the service was given them."""
    conf = zenoh.Config.from_file(str(source))
    for f, path in zenoh_file_fields(conf).items():
        where = located(path)
        if where != path:
            conf.insert_json5(f, json.dumps(str(where)))
    return conf

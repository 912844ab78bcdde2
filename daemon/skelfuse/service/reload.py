"""What a SIGHUP rebuilds: a pure plan from the running and the new config.

Only what changed is rebuilt. New cameras, fusion, simulator or daemon settings restart
the sources and the fuser (the cameras must stream again before the outputs can vouch);
a new ``[zenoh]``, JSON5 file content or cell name reopens the session (and so the
sources, a zenoh source holds it); a new port or baud rate reopens the serial line. The
chain's safety memory (latches, people lost from view) is never part of the plan: it
survives every reload (``SafetyChain.reconfigure``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from skelfuse.config import CellConfig, load_config, with_zenoh_file
from skelfuse.safety.chain import reset_verifier, robot_secret


@dataclass(frozen=True, slots=True)
class ReloadPlan:
    changed: tuple[str, ...]
    """The config's top-level tables that differ (and ``zenoh (the JSON5 file)``)."""
    zenoh: bool
    """Reopen the Zenoh session."""
    sources: bool
    """Restart the sources and the fuser."""
    serial: bool
    """Reopen the serial line."""

    @property
    def nothing(self) -> bool:
        return not self.changed


def _differ(old: CellConfig, new: CellConfig, *tables: str) -> bool:
    return any(old.raw.get(k) != new.raw.get(k) for k in tables)


def plan(
    old: CellConfig, new: CellConfig, old_zenoh_file: bytes, new_zenoh_file: bytes
) -> ReloadPlan:
    """The plan from ``old`` to ``new``; ``*_zenoh_file``: the JSON5 files' bytes."""
    changed = [k for k in sorted(set(old.raw) | set(new.raw)) if old.raw.get(k) != new.raw.get(k)]
    file_changed = old_zenoh_file != new_zenoh_file
    if file_changed and "zenoh" not in changed:
        changed.append("zenoh (the JSON5 file)")
    zenoh = file_changed or _differ(old, new, "zenoh", "cell")
    sources = zenoh or _differ(old, new, "cameras", "fusion", "sim", "daemon")
    serial = (old.serial.port, old.serial.baudrate) != (new.serial.port, new.serial.baudrate)
    return ReloadPlan(tuple(changed), zenoh, sources, serial)


def zenoh_file_bytes(cfg: CellConfig) -> bytes:
    """The Zenoh JSON5 file's bytes (empty without one or when unreadable)."""
    if cfg.zenoh.config is None:
        return b""
    try:
        return cfg.zenoh.config.read_bytes()
    except OSError:
        return b""


def read_new(path: Path, zenoh_file: Path | None) -> CellConfig:
    """The config a SIGHUP would run: ``path`` read and checked as at start (``--zenoh-config``
    in place of its ``[zenoh]``, the reset and robot keys readable); raises ConfigError or
    FatalError naming what is wrong."""
    new = load_config(path)
    if zenoh_file is not None:
        new = with_zenoh_file(new, zenoh_file)
    reset_verifier(new)
    robot_secret(new)
    return new

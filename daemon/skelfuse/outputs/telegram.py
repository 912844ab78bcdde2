"""The serial safety telegram, versions 1 and 2: 32 bytes, little-endian, CRC-32 protected.

Version 2 (opt-in, ``[serial] telegram_version = 2``) differs in one byte: byte 25,
reserved (0) in version 1, is the number of people in view (255 = unknown).

Pure: values in, bytes out and back, no I/O and no clock. The layout is documented for
PLC programmers in ``docs/plc-telegram.md``. :class:`TelegramChecker` is the receiver's
side (what a PLC must check), used by ``skelfuse plc-monitor`` and the tests.
"""

from __future__ import annotations

import binascii
import struct
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from skelfuse.safety.states import MAX_ZONES, NO_VALUE_U16, SafetyState, StatusBit

if TYPE_CHECKING:  # types only: the chain's modules import the states above
    from skelfuse.safety.assessment import Assessment
    from skelfuse.safety.judge import SafetyReport

MAGIC = b"SF"
VERSION = 1
"""The default version: PLC programs written to version 1 keep working."""
VERSIONS = (1, 2)
LENGTH = 32
PERSONS_UNKNOWN = 255
"""Version 2's byte 25 when the daemon cannot say how many people are in view."""

_LAYOUT = struct.Struct("<2sBBHHIHBBHHHBBBBH")
"""Bytes 0-27: magic, version, length, connection_id, sequence, timestamp_ms, data_age_ms,
state, status, zone_states, min_separation_mm, required_separation_mm, cameras_ok,
cameras_configured, zone_set, reserved (version 2: persons), config_digest. Then the
CRC-32 (u32) of them."""
_CRC = struct.Struct("<I")
assert _LAYOUT.size + _CRC.size == LENGTH


class TelegramError(ValueError):
    """A telegram that fails a check; ``fault`` names the check (a key of the fault counts)."""

    def __init__(self, fault: str, message: str) -> None:
        super().__init__(f"{fault}: {message}")
        self.fault = fault


@dataclass(frozen=True, slots=True)
class Telegram:
    """One telegram's fields (see the table in ``docs/plc-telegram.md``)."""

    connection_id: int
    sequence: int
    timestamp_ms: int
    """The sender's monotonic clock in ms, modulo 2^32."""
    data_age_ms: int
    """Age of the oldest camera frame behind the result; 65535 = no data."""
    state: SafetyState
    status: StatusBit
    zone_states: int
    """2 bits per zone slot 0-7 (slot i in bits 2i, 2i+1); empty slots read UNKNOWN (3)."""
    min_separation_mm: int = NO_VALUE_U16
    required_separation_mm: int = NO_VALUE_U16
    cameras_ok: int = 0
    cameras_configured: int = 0
    zone_set: int = 0
    config_digest: int = 0
    version: int = VERSION
    persons: int = 0
    """Version 2: people in view, 0-254, 255 = unknown (version 1 sends 0, reserved)."""

    def pack(self) -> bytes:
        """The 32 bytes on the wire; raises ValueError naming a field out of range."""
        for name, value, bits in (
            ("connection_id", self.connection_id, 16),
            ("sequence", self.sequence, 16),
            ("timestamp_ms", self.timestamp_ms, 32),
            ("data_age_ms", self.data_age_ms, 16),
            ("zone_states", self.zone_states, 16),
            ("min_separation_mm", self.min_separation_mm, 16),
            ("required_separation_mm", self.required_separation_mm, 16),
            ("cameras_ok", self.cameras_ok, 8),
            ("cameras_configured", self.cameras_configured, 8),
            ("zone_set", self.zone_set, 8),
            ("config_digest", self.config_digest, 16),
            ("persons", self.persons, 8),
        ):
            if not 0 <= value < (1 << bits):
                raise ValueError(
                    f"telegram field {name}: expected 0..{(1 << bits) - 1}, got {value}"
                )
        if self.version not in VERSIONS:
            raise ValueError(f"telegram field version: expected 1 or 2, got {self.version}")
        if self.status & ~0x3F:
            raise ValueError(
                f"telegram field status: bits 6-7 must be 0, got {int(self.status):#x}"
            )
        body = _LAYOUT.pack(
            MAGIC,
            self.version,
            LENGTH,
            self.connection_id,
            self.sequence,
            self.timestamp_ms,
            self.data_age_ms,
            int(self.state),
            int(self.status),
            self.zone_states,
            self.min_separation_mm,
            self.required_separation_mm,
            self.cameras_ok,
            self.cameras_configured,
            self.zone_set,
            self.persons if self.version >= 2 else 0,
            self.config_digest,
        )
        return body + _CRC.pack(binascii.crc32(body))

    @staticmethod
    def unpack(data: bytes, connection_id: int | None = None) -> Telegram:
        """Decode and check one telegram (magic, version, length, CRC, connection id, fields)."""
        if len(data) != LENGTH:
            raise TelegramError("length", f"expected {LENGTH} bytes, got {len(data)}")
        (
            magic,
            version,
            length,
            conn,
            seq,
            ts,
            age,
            state,
            status,
            zones,
            min_sep,
            req_sep,
            cams_ok,
            cams,
            zone_set,
            reserved,
            digest,
        ) = _LAYOUT.unpack_from(data)
        if magic != MAGIC:
            raise TelegramError("magic", f"expected {MAGIC!r}, got {magic!r}")
        if version not in VERSIONS:
            raise TelegramError("version", f"expected 1 or 2, got {version}")
        if length != LENGTH:
            raise TelegramError("length", f"length field: expected {LENGTH}, got {length}")
        (crc,) = _CRC.unpack_from(data, _LAYOUT.size)
        if crc != binascii.crc32(data[: _LAYOUT.size]):
            raise TelegramError("crc", f"CRC-32 {crc:#010x} does not match the bytes 0-27")
        if connection_id is not None and conn != connection_id:
            raise TelegramError("connection_id", f"expected {connection_id}, got {conn}")
        if state > SafetyState.UNKNOWN:
            raise TelegramError("state", f"expected 0..3, got {state}")
        if status & 0xC0 or (reserved and version == 1):
            raise TelegramError("reserved", "reserved bits or byte are not 0")
        return Telegram(
            conn,
            seq,
            ts,
            age,
            SafetyState(state),
            StatusBit(status),
            zones,
            min_sep,
            req_sep,
            cams_ok,
            cams,
            zone_set,
            digest,
            version,
            reserved if version >= 2 else 0,
        )

    def zone(self, slot: int) -> SafetyState:
        """The state of zone slot 0-7."""
        return SafetyState((self.zone_states >> (2 * slot)) & 0b11)


def pack_zone_states(states: Sequence[SafetyState]) -> int:
    """Up to 8 zone states (config order) -> the u16 field; slots with no zone read UNKNOWN."""
    if len(states) > MAX_ZONES:
        raise ValueError(f"at most {MAX_ZONES} zones per set, got {len(states)}")
    value = 0
    for slot in range(MAX_ZONES):
        s = states[slot] if slot < len(states) else SafetyState.UNKNOWN
        value |= int(s) << (2 * slot)
    return value


def telegram_of(
    assessment: Assessment,
    report: SafetyReport,
    connection_id: int,
    now_s: float,
    digest: int,
    state: SafetyState | None = None,
    version: int = VERSION,
) -> Telegram:
    """The telegram of one verdict at monotonic ``now_s`` (the serial link stamps its
    sequence number); ``state`` overrides the judged state (UNKNOWN on the way out, when
    the people count is unknown too)."""
    status = assessment.status
    if report.latched:
        status |= StatusBit.LATCHED
    if report.fail_safe:
        status |= StatusBit.FAIL_SAFE

    def mm(m: float | None) -> int:
        return NO_VALUE_U16 if m is None else min(int(m * 1000.0), NO_VALUE_U16 - 1)

    return Telegram(
        connection_id=connection_id,
        sequence=0,
        timestamp_ms=int(now_s * 1000.0) & 0xFFFFFFFF,
        data_age_ms=assessment.data_age_ms,
        state=report.state if state is None else state,
        status=status,
        zone_states=pack_zone_states([s for _, s, _ in report.zones]),
        min_separation_mm=mm(report.separation_m),
        required_separation_mm=mm(report.required_m),
        cameras_ok=assessment.cameras_ok,
        cameras_configured=assessment.cameras_configured,
        zone_set=report.zone_set_index,
        config_digest=digest,
        version=version,
        persons=(
            PERSONS_UNKNOWN
            if report.persons is None or state is not None
            else min(report.persons, PERSONS_UNKNOWN - 1)
        ),
    )


@dataclass(slots=True)
class TelegramChecker:
    """The receiver's checks over a byte stream, with an injected clock (seconds).

    Finds telegrams in the stream (resynchronising on the magic after garbage), checks each
    (magic, version, length, CRC, connection id), that the sequence advances by one
    (wrapping at 65535), that the data age is under ``max_data_age_ms``, that the zone set
    and config digest are the expected ones (where given), and that no more
    than ``watchdog_ms`` pass between good telegrams. Any failure is a fault: the PLC
    must treat it as STOP.
    """

    connection_id: int | None = None
    max_data_age_ms: int = 200
    watchdog_ms: int = 150
    zone_set: int | None = None
    """The zone set index the receiver expects (None: any); another is a ``zone_set`` fault."""
    config_digest: int | None = None
    """The config digest the receiver expects (None: any); another is a ``config_digest``
    fault (the daemon runs a config the PLC was not set up for)."""
    faults: Counter[str] = field(default_factory=Counter)
    good: int = 0
    last: Telegram | None = None
    last_good_at: float | None = None
    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes, now: float) -> list[Telegram]:
        """Consume received bytes; returns the telegrams that passed every check."""
        self._buffer.extend(data)
        out: list[Telegram] = []
        while True:
            start = self._buffer.find(MAGIC)
            if start < 0:
                keep = 1 if self._buffer.endswith(MAGIC[:1]) else 0
                if len(self._buffer) > keep:
                    self.faults["garbage"] += 1
                del self._buffer[: len(self._buffer) - keep]
                break
            if start > 0:
                self.faults["garbage"] += 1
                del self._buffer[:start]
            if len(self._buffer) < LENGTH:
                break
            frame = bytes(self._buffer[:LENGTH])
            try:
                t = Telegram.unpack(frame, self.connection_id)
            except TelegramError as e:
                self.faults[e.fault] += 1
                del self._buffer[:1]  # resynchronise on the next magic
                continue
            del self._buffer[:LENGTH]
            if self._accept(t, now):
                out.append(t)
        return out

    def _accept(self, t: Telegram, now: float) -> bool:
        ok = True
        if self.last is not None and t.sequence != (self.last.sequence + 1) & 0xFFFF:
            self.faults["sequence"] += 1
            ok = False
        if t.data_age_ms != NO_VALUE_U16 and t.data_age_ms > self.max_data_age_ms:
            self.faults["data_age"] += 1
            ok = False
        if self.zone_set is not None and t.zone_set != self.zone_set:
            self.faults["zone_set"] += 1
            ok = False
        if self.config_digest is not None and t.config_digest != self.config_digest:
            self.faults["config_digest"] += 1
            ok = False
        self.last = t
        if ok:
            self.good += 1
            self.last_good_at = now
        return ok

    def watchdog_expired(self, now: float) -> bool:
        """True when no good telegram came for longer than ``watchdog_ms``."""
        if self.last_good_at is None:
            return False
        return (now - self.last_good_at) * 1000.0 > self.watchdog_ms

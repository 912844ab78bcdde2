"""What the safety outputs say: the state of a zone and of the cell, the status bits, and
how many zones one set may have. The telegram (``outputs/telegram.py``) carries them; the
chain decides them."""

from __future__ import annotations

from enum import IntEnum, IntFlag

MAX_ZONES = 8
"""Zones per zone set: the telegram carries 2 bits for each of 8 zones."""
NO_VALUE_U16 = 0xFFFF
"""A u16 output with no value (no data, no separation, not configured) reads 65535."""


class SafetyState(IntEnum):
    """What the PLC acts on. UNKNOWN means STOP to the PLC."""

    CLEAR = 0
    WARN = 1
    STOP = 2
    UNKNOWN = 3


class StatusBit(IntFlag):
    """The telegram's status byte (byte 15)."""

    PERSON = 1 << 0
    """A person is present."""
    DEGRADED = 1 << 1
    """A configured camera is missing or stale."""
    CALIBRATED = 1 << 2
    """Every camera has extrinsics, and none whose calibration recorded a residual over
    ``[safety] max_calibration_residual_m``."""
    FAIL_SAFE = 1 << 3
    """No valid data: the state is forced to UNKNOWN."""
    LATCHED = 1 << 4
    """A restart interlock holds a STOP until reset."""
    EXTRAPOLATING = 1 << 5
    """Some link is filled by the filter's prediction."""

"""The pure assessment behind every telegram and status message: numbers in, state out."""

from __future__ import annotations

from dataclasses import dataclass

from skelfuse.safety.states import NO_VALUE_U16, SafetyState, StatusBit


@dataclass(frozen=True, slots=True)
class Assessment:
    """What the outputs say about one instant."""

    state: SafetyState
    status: StatusBit
    data_age_ms: int
    """Age of the oldest fresh camera frame behind the result; 65535 = no data."""
    cameras_ok: int
    cameras_configured: int
    stale: tuple[str, ...]
    """Configured cameras with no frame in the staleness window."""
    reason: str
    """Why the state is what it is, for the status line and the log."""


def assess(
    now: float,
    camera_last_t: dict[str, float],
    staleness_s: float,
    fused_valid: bool,
    calibrated: bool,
    extrapolating: bool,
    internal_error: str | None = None,
    cannot_vouch: str | None = None,
    uncalibrated: str | None = None,
) -> Assessment:
    """Whether the daemon can vouch at ``now`` (seconds, the observations' clock).

    UNKNOWN (fail-safe) on an internal error, no calibration, or every camera stale; one
    camera of several stale sets the degraded bit. What is seen is judged afterwards
    (:mod:`skelfuse.safety.judge`): a person in view but not fused is UNKNOWN there.
    """
    fresh = {n: now - t for n, t in camera_last_t.items() if 0.0 <= now - t < staleness_s}
    stale = tuple(n for n in camera_last_t if n not in fresh)
    age = NO_VALUE_U16 if not fresh else min(int(1000.0 * max(fresh.values())), NO_VALUE_U16 - 1)
    status = StatusBit(0)
    if calibrated:
        status |= StatusBit.CALIBRATED
    if stale:
        status |= StatusBit.DEGRADED
    if fused_valid:
        status |= StatusBit.PERSON
    if extrapolating:
        status |= StatusBit.EXTRAPOLATING
    reason = "ok"
    if internal_error is not None:
        reason = f"internal error: {internal_error}"
    elif cannot_vouch is not None:
        reason = cannot_vouch
    elif not calibrated:
        reason = uncalibrated or "not calibrated"
    elif not fresh:
        reason = "no camera delivers"
    if reason != "ok":
        return Assessment(
            SafetyState.UNKNOWN,
            status | StatusBit.FAIL_SAFE,
            age,
            len(fresh),
            len(camera_last_t),
            stale,
            reason,
        )
    return Assessment(SafetyState.CLEAR, status, age, len(fresh), len(camera_last_t), stale, reason)

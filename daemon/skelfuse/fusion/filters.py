"""Streaming filters of Sec. 2.5, run on a fixed fusion tick.

Both filters assume a steady sampling rate; cameras do not give one (15 to 30 Hz, dropped
frames), so the fuser steps them on a fixed tick (``FusionParams.tick_hz``) with the newest
fresh measurement of each link (a zero-order-hold resample).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
MASK = NDArray[np.bool_]


def butterworth_lowpass(order: int, cutoff_nyquist: float) -> tuple[F64, F64]:
    """Digital Butterworth low-pass ``(b, a)``, cutoff as a fraction of Nyquist: the
    analog prototype's poles on the unit circle, pre-warped, through the bilinear
    transform (the same design and the same numbers as ``scipy.signal.butter``, written
    here because importing ``scipy.signal`` costs the daemon a second at every start)."""
    m = np.arange(-order + 1, order, 2)
    poles = -np.exp(1j * np.pi * m / (2 * order))  # the analog prototype, cutoff 1 rad/s
    warped = 4.0 * math.tan(math.pi * cutoff_nyquist / 2.0)  # pre-warped, sampling at 2
    poles = warped * poles
    digital = (4.0 + poles) / (4.0 - poles)  # bilinear transform; every zero goes to -1
    gain = warped**order * np.real(1.0 / np.prod(4.0 - poles))
    b: F64 = gain * np.poly(-np.ones(order))
    a: F64 = np.real(np.poly(digital))
    return b, a


def steady_state(b: F64, a: F64) -> F64:
    """The filter's state (Direct Form II transposed) for a unit step held for ever: the
    state that starts it with no transient (what ``scipy.signal.lfilter_zi`` gives)."""
    n = a.size - 1
    companion = np.zeros((n, n))
    companion[0] = -a[1:] / a[0]
    companion[1:, :-1] += np.eye(n - 1)
    out: F64 = np.linalg.solve(np.eye(n) - companion.T, b[1:] - a[1:] * b[0])
    return out


class StreamingButterworth:
    """Causal low-pass filter per channel, state kept between calls (Direct Form II transposed).

    ``cutoff_ratio`` is the cutoff as a fraction of the sampling rate (paper: 0.25, i.e.
    scipy's ``butter(2, 0.5)`` in units of Nyquist).
    """

    def __init__(self, channels: int, order: int = 2, cutoff_ratio: float = 0.25) -> None:
        if not 0.0 < cutoff_ratio < 0.5:
            raise ValueError(f"cutoff_ratio must be in (0, 0.5) of the rate, got {cutoff_ratio}")
        self.b, self.a = butterworth_lowpass(order, 2.0 * cutoff_ratio)
        self._zi_unit = steady_state(self.b, self.a)
        self.z: F64 = np.zeros((order, channels))
        self.started = False

    def reset(self, x0: F64) -> None:
        """Start in steady state at ``x0`` ``(C,)`` so there is no start-up transient."""
        self.z = self._zi_unit[:, None] * x0[None, :]
        self.started = True

    def step(self, x: F64) -> F64:
        """Filter one sample per channel ``(C,)``; returns the filtered sample."""
        if not self.started:
            self.reset(x)
        b, a, z = self.b, self.a, self.z
        y = b[0] * x + z[0]
        n = z.shape[0]
        for i in range(n - 1):
            z[i] = b[i + 1] * x + z[i + 1] - a[i + 1] * y
        z[n - 1] = b[n] * x - a[n] * y
        out: F64 = y
        return out


def decay_per_tick(decay_rate_per_s: float, dt: float) -> float:
    """delta for one step of ``dt`` seconds from a decay rate per second.

    The paper's delta = 0.3 per step at 30 Hz keeps (1 - delta)^30 = 2.3e-5 of a velocity
    after one second, i.e. a rate of -30 ln(0.7) = 10.7 /s; (1 - delta) = exp(-rate dt).
    """
    return 1.0 - math.exp(-decay_rate_per_s * dt)


def decay_rate_from_step(delta: float, rate_hz: float) -> float:
    """The per-second decay rate equivalent to ``delta`` per step at ``rate_hz``."""
    if not 0.0 <= delta < 1.0:
        raise ValueError(f"delta must be in [0, 1), got {delta}")
    return -math.log(1.0 - delta) * rate_hz


def abg_predict(x: F64, v: F64, a: F64, dt: float) -> tuple[F64, F64, F64]:
    """Constant-acceleration prediction (the corrected Eqs. 16-18, predict half)."""
    # x- = x + x' dt + x'' dt^2 / 2;  x'- = x' + x'' dt;  x''- = x''
    return x + v * dt + 0.5 * a * dt * dt, v + a * dt, a.copy()


def abg_update(
    pred: tuple[F64, F64, F64],
    z: F64,
    dt: float,
    alpha: float,
    beta: float,
    gamma: float,
    delta: float,
) -> tuple[F64, F64, F64]:
    """Measurement update with decay (Eqs. 16-18 as intended; every left side is printed x_n,n)."""
    xp, vp, ap = pred
    r = z - xp  # residual
    x = xp + alpha * r
    v = (1.0 - delta) * vp + beta * r / dt
    a = (1.0 - delta) * ap + gamma * r / (0.5 * dt * dt)
    return x, v, a


class AlphaBetaGammaFilter:
    """The alpha-beta-gamma filter with decay, per channel, on a fixed step ``dt``.

    Channels without a measurement take the prediction as measurement (Sec. 2.5), so their
    velocity and acceleration decay towards zero the longer the extrapolation runs.
    """

    def __init__(
        self,
        channels: int,
        dt: float,
        alpha: float = 0.5,
        beta: float = 0.1,
        gamma: float = 0.001,
        decay_rate_per_s: float = decay_rate_from_step(0.3, 30.0),
    ) -> None:
        self.dt = dt
        self.alpha, self.beta, self.gamma = alpha, beta, gamma
        self.delta = decay_per_tick(decay_rate_per_s, dt)
        self.x: F64 = np.zeros(channels)
        self.v: F64 = np.zeros(channels)
        self.a: F64 = np.zeros(channels)
        self.started = False

    def reset(self, x0: F64) -> None:
        """Start at ``x0`` at rest."""
        self.x = x0.astype(np.float64, copy=True)
        self.v = np.zeros_like(self.x)
        self.a = np.zeros_like(self.x)
        self.started = True

    def predicted(self) -> F64:
        """The prediction for the next step (no state change)."""
        return abg_predict(self.x, self.v, self.a, self.dt)[0]

    def step(self, z: F64, measured: MASK | None = None) -> F64:
        """Advance one step; ``z`` ``(C,)``; where ``measured`` is False, z is ignored."""
        if not self.started:
            self.reset(z)
            return self.x
        pred = abg_predict(self.x, self.v, self.a, self.dt)
        zz = z if measured is None else np.where(measured, z, pred[0])
        self.x, self.v, self.a = abg_update(
            pred, zz, self.dt, self.alpha, self.beta, self.gamma, self.delta
        )
        return self.x


def smoothing_factor(cutoff_hz: F64 | float, dt: float) -> F64:
    """Exponential smoothing factor of a first-order low-pass at ``cutoff_hz`` for step dt."""
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz, dtype=np.float64))
    out: F64 = 1.0 / (1.0 + tau / dt)
    return out


class AdaptiveSmoother:
    """A speed-adaptive low-pass (the "one euro" filter of Casiez et al., CHI 2012), per channel.

    The cutoff rises with the estimated speed of each group of channels (one link's
    quaternion, or one position): ``cutoff = min_cutoff + speed_coeff * max(0, speed -
    speed_floor)``, the floor being the speed that measurement noise alone shows. Still, it
    smooths hard (jitter gone); moving, it follows with little lag, which a fixed cutoff
    cannot do both. Channels without a measurement are extrapolated with the estimated
    velocity, which decays at ``decay_rate_per_s`` as in the paper's filter.
    """

    def __init__(
        self,
        channels: int,
        group: int,
        dt: float,
        min_cutoff_hz: float,
        speed_coeff: float,
        derivative_cutoff_hz: float = 1.0,
        decay_rate_per_s: float = decay_rate_from_step(0.3, 30.0),
        speed_floor: float = 0.0,
    ) -> None:
        if channels % group:
            raise ValueError(f"channels ({channels}) must be a multiple of group ({group})")
        self.group, self.dt = group, dt
        self.min_cutoff, self.speed_coeff, self.speed_floor = (
            min_cutoff_hz,
            speed_coeff,
            speed_floor,
        )
        self.a_d = float(smoothing_factor(derivative_cutoff_hz, dt))
        self.delta = decay_per_tick(decay_rate_per_s, dt)
        self.x: F64 = np.zeros(channels)
        self.v: F64 = np.zeros(channels)
        self.started = False

    def reset(self, x0: F64) -> None:
        self.x = x0.astype(np.float64, copy=True)
        self.v = np.zeros_like(self.x)
        self.started = True

    def predicted(self) -> F64:
        """Where the state goes next step without a measurement."""
        out: F64 = self.x + self.v * self.dt
        return out

    def step(self, z: F64, measured: MASK | None = None) -> F64:
        if not self.started:
            self.reset(z)
            return self.x
        m = np.ones(self.x.shape, dtype=bool) if measured is None else measured
        residual = np.where(m, z - self.x, 0.0)  # z is ignored where not measured
        self.v += self.a_d * np.where(m, residual / self.dt - self.v, 0.0)
        v = self.v.reshape(-1, self.group)
        speed = np.sqrt(np.einsum("gi,gi->g", v, v))
        # The speed that measurement noise alone shows (speed_floor) does not open the filter.
        cutoff = self.min_cutoff + self.speed_coeff * np.maximum(speed - self.speed_floor, 0.0)
        a = np.repeat(smoothing_factor(cutoff, self.dt), self.group)
        self.x = self.x + np.where(m, a * residual, self.v * self.dt)
        self.v = np.where(m, self.v, (1.0 - self.delta) * self.v)
        return self.x

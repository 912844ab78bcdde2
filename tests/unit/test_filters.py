import numpy as np
import pytest
from scipy import signal

from skelfuse.fusion.filters import (
    AdaptiveSmoother,
    AlphaBetaGammaFilter,
    StreamingButterworth,
    butterworth_lowpass,
    decay_per_tick,
    decay_rate_from_step,
    steady_state,
)


def test_streaming_butterworth_matches_scipy_lfilter():
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(300, 5)), axis=0)
    f = StreamingButterworth(5, order=2, cutoff_ratio=0.25)
    out = np.array([f.step(row) for row in x])
    b, a = signal.butter(2, 0.5)
    zi = signal.lfilter_zi(b, a)
    for c in range(5):
        expected, _ = signal.lfilter(b, a, x[:, c], zi=zi * x[0, c])
        np.testing.assert_allclose(out[:, c], expected, atol=1e-10)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
@pytest.mark.parametrize("cutoff", [0.05, 0.3, 0.5, 0.8, 0.95])
def test_the_butterworth_design_gives_scipys_numbers(order, cutoff):
    """Our own design (the daemon does not import scipy.signal) against scipy's."""
    b, a = butterworth_lowpass(order, cutoff)
    b0, a0 = signal.butter(order, cutoff)
    np.testing.assert_allclose(b, b0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a, a0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(steady_state(b, a), signal.lfilter_zi(b0, a0), rtol=1e-10)
    assert b.sum() / a.sum() == pytest.approx(1.0)  # unit gain at rest


def test_butterworth_rejects_bad_cutoff():
    with pytest.raises(ValueError, match="cutoff_ratio"):
        StreamingButterworth(1, cutoff_ratio=0.6)


def test_abg_tracks_a_ramp_and_decays_when_extrapolating():
    dt = 1 / 30
    f = AlphaBetaGammaFilter(1, dt)
    for k in range(300):
        f.step(np.array([0.5 * k * dt]))
    assert abs(f.x[0] - 0.5 * 299 * dt) < 0.02
    # The decay also acts while measuring (Eq. 17 as intended), so the velocity estimate
    # settles below the true 0.5 m/s and a steady lag makes up for it.
    assert 0.1 < f.v[0] < 0.5
    v0 = f.v[0]
    for _ in range(30):  # one second without measurements
        f.step(np.array([np.nan]), np.array([False]))
    assert abs(f.v[0]) < 0.001 * abs(v0) + 1e-9
    assert np.isfinite(f.x[0])


def test_decay_is_per_second_whatever_the_tick():
    rate = decay_rate_from_step(0.3, 30.0)
    assert abs(decay_per_tick(rate, 1 / 30) - 0.3) < 1e-12
    # one second at 60 Hz keeps the same fraction as one second at 30 Hz
    keep30 = (1 - decay_per_tick(rate, 1 / 30)) ** 30
    keep60 = (1 - decay_per_tick(rate, 1 / 60)) ** 60
    assert abs(keep30 - keep60) < 1e-12


def test_adaptive_smoother_lags_less_when_moving_and_smooths_when_still():
    dt = 1 / 30
    rng = np.random.default_rng(0)
    t = np.arange(300) * dt
    truth = np.where(t < 5, 0.0, 2.0 * (t - 5))  # still, then a fast ramp
    z = truth + rng.normal(0, 0.02, t.size)
    adaptive = AdaptiveSmoother(1, 1, dt, min_cutoff_hz=1.0, speed_coeff=10.0)
    abg = AlphaBetaGammaFilter(1, dt)
    out_a = np.array([adaptive.step(np.array([v]))[0] for v in z])
    out_b = np.array([abg.step(np.array([v]))[0] for v in z])
    still = (t > 1) & (t < 5)
    moving = t > 7
    assert np.std(out_a[still] - truth[still]) < 0.6 * 0.02  # jitter cut at rest
    lag_a = np.mean(np.abs(out_a[moving] - truth[moving]))
    lag_b = np.mean(np.abs(out_b[moving] - truth[moving]))
    assert lag_a < 0.6 * lag_b
    # without measurements it extrapolates with a decaying velocity
    x0 = adaptive.x[0]
    for _ in range(60):
        adaptive.step(np.array([np.nan]), np.array([False]))
    assert np.isfinite(adaptive.x[0])
    assert adaptive.x[0] > x0
    assert abs(adaptive.v[0]) < 1e-3

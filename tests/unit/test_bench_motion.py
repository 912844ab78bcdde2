"""The speed breakdown and lag of the accuracy benchmark, on trajectories whose answer is
known: a joint at constant speed, an estimate delayed by a known time, a scripted jump."""

from __future__ import annotations

import math

import numpy as np

from skelfuse.bench.accuracy import spikes
from skelfuse.bench.motion import by_band, distribution, lag_s, true_speed


def _two_cameras(n: int = 200) -> tuple[np.ndarray, list[str]]:
    """Capture times of two 30 Hz cameras 7 ms apart, interleaved as they arrive."""
    left = np.arange(n) / 30.0
    times = np.stack([left, left + 0.007], axis=1).reshape(-1)
    return times, ["left", "right"] * n


def test_true_speed_of_a_joint_at_constant_velocity():
    times, cams = _two_cameras()
    truth = np.zeros((times.size, 1, 3))
    truth[:, 0, 0] = 2.0 * times  # 2 m/s along x
    truth[:, 0, 1] = 1.5 * times  # and 1.5 m/s along y: 2.5 m/s
    speed = true_speed(times, cams, truth)
    assert speed.shape == (times.size, 1)
    np.testing.assert_allclose(speed, 2.5, rtol=1e-9)


def test_bands_count_errors_where_the_estimate_had_the_joint_and_its_coverage():
    speed = np.array([0.1, 0.2, 1.0, 1.0, 2.0, 4.0, 12.0])
    error = np.array([0.01, 0.03, 0.05, np.nan, 0.10, 0.20, 0.5])
    out = by_band(error, speed, np.ones(7, dtype=bool))
    assert out["0-0.5 m/s"] == {"error_cm": 2.0, "n": 2, "coverage": 1.0}
    assert out["0.5-1.5 m/s"]["n"] == 2
    assert out["0.5-1.5 m/s"]["coverage"] == 0.5
    assert math.isclose(out["0.5-1.5 m/s"]["error_cm"], 5.0)
    assert math.isclose(out["3-10 m/s"]["error_cm"], 20.0)
    assert sum(b["n"] for b in out.values()) == 6  # the 12 m/s jump is in no band
    shares = distribution(speed, np.ones(7, dtype=bool))
    assert math.isclose(shares["jumps"], 1 / 7)
    assert math.isclose(shares["0-0.5 m/s"], 2 / 7)


def test_the_lag_of_a_delayed_estimate_is_found():
    times, _ = _two_cameras(300)
    truth = np.stack([np.sin(3.0 * times), np.cos(2.0 * times), 0.1 * times], axis=1)
    delayed = np.stack(
        [np.sin(3.0 * (times - 0.06)), np.cos(2.0 * (times - 0.06)), 0.1 * (times - 0.06)], axis=1
    )
    moving = np.ones(times.size, dtype=bool)
    assert math.isclose(lag_s(times, delayed, truth, moving), 0.06, abs_tol=1e-9)
    assert lag_s(times, truth, truth, moving) == 0.0
    assert math.isnan(lag_s(times[:10], truth[:10], truth[:10], moving[:10]))


def test_spikes_count_the_samples_over_30_cm_and_their_longest_run():
    errors = [0.05] * 200 + [0.35, 0.4, 0.1, 0.31, 0.5, 0.45, 0.05]
    out = spikes(errors)
    assert out["over_30cm"] == 5
    assert out["longest_run_over_30cm"] == 3
    assert math.isclose(out["max_cm"], 50.0)
    assert 5.0 <= out["p99_cm"] <= 50.0

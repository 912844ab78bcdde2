import numpy as np

from skelfuse.fusion.lengths import LengthCapture, LengthCaptureParams
from skelfuse.skeleton import Link

TRUE = np.array([0.376, 0.094, 0.18, 0.18, 0.325, 0.255, 0.325, 0.255])


def noisy_frames(rng, n, sigma=0.017, outliers=0.0):
    """Link lengths as a camera measures them: ~1 cm per joint at 1.2 m -> ~1.7 cm per link."""
    frames = TRUE + rng.normal(0, sigma, (n, TRUE.size))
    frames[:, Link.NECK] = frames[:, Link.SPINE] / 4  # derived spine: neck is a fixed share
    frames[:, Link.RIGHT_CLAVICLE] = frames[:, Link.LEFT_CLAVICLE]  # derived shoulder midpoint
    bad = rng.random(frames.shape) < outliers
    frames[bad] += rng.uniform(0.2, 1.5, bad.sum())  # the wall behind read as a wrist
    return frames


def frames_to_capture(params, frames):
    cap = LengthCapture(params)
    for i, f in enumerate(frames):
        if cap.push(f):
            return i + 1, cap.nominal
    return None, None


def test_defaults_converge_within_a_few_seconds_under_depth_noise():
    for seed in range(10):
        rng = np.random.default_rng(seed)
        n, nominal = frames_to_capture(LengthCaptureParams(), noisy_frames(rng, 90, outliers=0.02))
        assert n is not None, f"seed {seed}: not captured"
        assert n <= 60, f"seed {seed}: not captured in 2 s at 30 Hz"
        assert np.abs(nominal - TRUE).max() < 0.03


def test_paper_thresholds_do_not_converge_under_the_same_noise():
    rng = np.random.default_rng(0)
    n, _ = frames_to_capture(LengthCaptureParams.paper(), noisy_frames(rng, 300))
    assert n is None


def test_paper_thresholds_converge_on_clean_data_and_need_20_frames():
    rng = np.random.default_rng(1)
    n, nominal = frames_to_capture(LengthCaptureParams.paper(), noisy_frames(rng, 40, sigma=0.002))
    assert n == 20
    np.testing.assert_allclose(nominal, TRUE, atol=0.01)


def test_incomplete_frames_do_not_count_and_reset_forgets():
    cap = LengthCapture(LengthCaptureParams())
    f = TRUE.copy()
    f[Link.LEFT_FOREARM] = np.nan
    for _ in range(30):
        assert not cap.push(f)
    assert cap.frames == 0
    for _ in range(20):
        cap.push(TRUE)
    assert cap.nominal is not None
    cap.reset()
    assert cap.nominal is None
    assert cap.frames == 0


def test_ratio_check_rejects_an_arm_longer_than_the_spine():
    long_arm = TRUE.copy()
    long_arm[Link.LEFT_UPPER_ARM] = 0.45
    cap = LengthCapture(LengthCaptureParams())
    for _ in range(40):
        cap.push(long_arm)
    assert cap.nominal is None

"""The arm's joint filter: noisy encoders averaged, a real motion followed, a jump restarts it."""

from __future__ import annotations

import numpy as np

from agents.joint_filter import JointFilter, JointFilterSettings

DT = 0.01


def test_encoder_noise_averages_while_a_motion_is_followed() -> None:
    rng = np.random.default_rng(0)
    f = JointFilter(6, JointFilterSettings())
    raw_err, est_err = [], []
    for k in range(600):
        t = k * DT
        rate = np.full(6, 0.3 if k < 300 else 0.0)  # moving, then pressing still
        true = np.minimum(t, 3.0) * 0.3 * np.ones(6)
        q = true + rng.normal(0.0, 0.002, 6)
        est, est_rate = f.update(t, q, rate)
        if k > 50:
            raw_err.append(q - true)
            est_err.append(est - true)
    raw, est = np.std(raw_err), np.std(est_err)
    assert raw > 0.0018 and est < raw / 3  # a third of the encoder noise, or less
    assert abs(np.mean(est_err)) < 3e-4  # and no lag behind the motion
    np.testing.assert_allclose(est_rate, 0.0, atol=0.01)


def test_a_jump_restarts_the_filter_at_the_reading() -> None:
    f = JointFilter(2, JointFilterSettings())
    for k in range(100):
        f.update(k * DT, np.zeros(2), np.zeros(2))
    q, _ = f.update(1.0, np.array([0.5, 0.0]), np.zeros(2))
    np.testing.assert_allclose(q, [0.5, 0.0])
    # A clock that goes back (a restarted driver) restarts it too.
    q, _ = f.update(0.0, np.array([0.1, 0.2]), np.zeros(2))
    np.testing.assert_allclose(q, [0.1, 0.2])

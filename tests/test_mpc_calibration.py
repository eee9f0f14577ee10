"""Steering calibration between the MPC's model and the rack (festgp.mpc.calibration)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from festgp.control.base import StateEstimate
from festgp.mpc.calibration import SteeringOffsetEstimator
from festgp.mpc.config import Calibration, MPCConfigError
from festgp.mpc.controller import MPCController

DELAY_S = 0.2


def _drive(cal: SteeringOffsetEstimator, gain, offset_rad, angles, v=12.0, seed=0, hold=20):
    """Feed ``cal`` 20 Hz samples: each angle in ``angles`` is sent for ``hold`` steps, reaches
    the wheels DELAY_S later, and the yaw rate is the linear bicycle's steady state for the
    wheels' angle, plus noise."""
    rng = np.random.default_rng(seed)
    sent = np.repeat(np.asarray(angles, dtype=float), hold)
    lag = round(DELAY_S / 0.05)
    used = 0
    for i, delta in enumerate(sent):
        t = 0.05 * i
        cal.record(t, delta)
        wheels = gain * sent[max(i - lag, 0)] + offset_rad
        used += cal.update(t, v, cal.yaw_gain(v) * wheels + rng.normal(0.0, 0.005))
    return used


def test_offset_is_recovered_from_steady_driving(params):
    """Straights and gentle curves with the wheels at 0.95 x sent + 0.4 deg: the offset comes
    out within 0.03 deg; the gain stays at the prior's 1 (estimate_gain off)."""
    cal = SteeringOffsetEstimator(params, Calibration(mode="online"), DELAY_S)
    angles = np.random.default_rng(1).uniform(-0.02, 0.02, 30)
    used = _drive(cal, 0.95, math.radians(0.4), angles)
    g, b = cal.active
    assert used > 200 and cal.samples == used
    assert math.degrees(b) == pytest.approx(0.4, abs=0.03)
    assert g == 1.0


def test_gain_and_offset_are_recovered_when_asked(params):
    cal = SteeringOffsetEstimator(params, Calibration(mode="online", estimate_gain=True), DELAY_S)
    angles = np.random.default_rng(2).uniform(-0.04, 0.04, 40)
    _drive(cal, 0.95, math.radians(0.4), angles, v=10.0)
    g, b = cal.active
    assert g == pytest.approx(0.95, abs=0.01)
    assert math.degrees(b) == pytest.approx(0.4, abs=0.05)


def test_unsteady_steering_slow_driving_and_hard_cornering_are_not_used(params):
    cal = SteeringOffsetEstimator(params, Calibration(mode="online"), DELAY_S)
    wiggle = 0.05 * np.sin(np.arange(200))  # the angle changes every step
    assert _drive(cal, 1.0, 0.0, wiggle, hold=1) == 0
    assert _drive(cal, 1.0, 0.0, [0.0] * 5, v=3.0) == 0  # below min_speed_mps
    assert not cal.update(100.0, 15.0, 0.8)  # 12 m/s^2 lateral: beyond the linear tyre
    assert not cal.update(math.nan, 15.0, 0.0)
    assert cal.samples == 0 and cal.active == (1.0, 0.0)  # the prior until min_samples


def test_mapping_round_trips_and_uses_the_models_own_calibration(params):
    """wheels = g sent + b = g_m model + b_m: to_sent and to_model are inverse, and a model that
    already holds the true calibration sends its angle unchanged."""
    cal = SteeringOffsetEstimator(params, Calibration(mode="fixed", gain=0.95, offset_deg=0.4), 0.2)
    for x in (-0.3, 0.0, 0.12):
        assert cal.to_model(cal.to_sent(x)) == pytest.approx(x, abs=1e-15)
        assert 0.95 * cal.to_sent(x) + math.radians(0.4) == pytest.approx(x, abs=1e-15)
    st = dataclasses.replace(params.steering, gain=0.95, offset_rad=math.radians(0.4))
    knows = dataclasses.replace(params, steering=st)
    cal2 = SteeringOffsetEstimator(knows, Calibration(mode="fixed", gain=0.95, offset_deg=0.4), 0.2)
    assert cal2.to_sent(0.1) == pytest.approx(0.1, abs=1e-15)
    off = SteeringOffsetEstimator(params, Calibration(mode="off"), 0.2)
    assert off.to_sent(0.1) == 0.1 and off.to_model(0.1) == 0.1
    # no prior given: the model's own map (a fitted car's), so nothing changes until estimated
    online = SteeringOffsetEstimator(knows, Calibration(mode="online"), 0.2)
    assert online.active == pytest.approx((0.95, math.radians(0.4)), abs=1e-15)
    assert online.to_sent(0.1) == pytest.approx(0.1, abs=1e-15)


def test_an_unset_prior_reads_from_yaml(tmp_path):
    from festgp.mpc.config import load_mpc_config

    assert load_mpc_config("default").calibration.gain is None
    f = tmp_path / "mpc.yaml"
    f.write_text("calibration: {mode: fixed, gain: null, offset_deg: 0.3}\n")
    cal = load_mpc_config(f).calibration
    assert cal.gain is None and cal.offset_deg == 0.3
    f.write_text("calibration: {gain: fast}\n")
    with pytest.raises(MPCConfigError, match="expected a number"):
        load_mpc_config(f)


def test_bad_calibration_settings_are_refused(params):
    with pytest.raises(MPCConfigError, match=r"calibration\.mode"):
        MPCController(params, calibration={"mode": "auto"})
    with pytest.raises(MPCConfigError, match=r"calibration\.gain"):
        MPCController(params, calibration={"gain": 0.0})


def test_controller_sends_the_angle_that_turns_the_wheels_as_planned(params, track):
    """Fixed calibration 0.95 / 0.4 deg: the command's rate moves the sent angle to where
    0.95 x sent + 0.4 deg is the model's next angle, which the delay buffer keeps."""
    c = MPCController(params, calibration={"mode": "fixed", "gain": 0.95, "offset_deg": 0.4})
    c.reset(track)
    x, y, yaw = track.start_pose
    sent = 0.01
    est = StateEstimate(1.0, 0.9, x, y, yaw, 6.0, 0.0, 0.0, sent, sent, yaw_rate_fresh=True)
    cmd = c.step(est)
    sent_next = sent + cmd.steer_rate_radps / c.rate_hz
    assert math.isfinite(cmd.steer_rate_radps)
    assert c.buffer.delta[-1] == pytest.approx(0.95 * sent_next + math.radians(0.4), abs=1e-12)
    assert c.statistics()["steering_calibration"]["offset_deg"] == pytest.approx(0.4)

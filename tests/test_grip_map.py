"""The grip map (festgp.mpc.grip): the NIS estimate per bin, the error it turns into a friction
factor, forgetting, wrap-around, bad input; and the MPC's use of it (friction usage per stage,
the target speed)."""

from __future__ import annotations

import numpy as np
import pytest

from festgp.mpc.grip import GripMap, GripMapConfig

MU_G = 17.0  # m/s^2
R = 0.5  # expected innovation variance (m^2/s^4)


def _observe(grip, s, t, extra_std, rng):
    nu = rng.normal(0.0, np.sqrt(R + extra_std**2), size=len(s))
    grip.update(s, t, nu, np.full(len(s), R))


def test_a_model_as_good_as_it_says_keeps_the_full_grip():
    rng = np.random.default_rng(0)
    grip = GripMap(300.0, True, MU_G)
    s = rng.uniform(0.0, 300.0, 20000)
    _observe(grip, s, np.linspace(0.0, 100.0, len(s)), 0.0, rng)
    assert grip.counts["observed"] == 20000
    assert np.all(np.abs(grip.nis() - 1.0) < 0.3)
    # beyond chance at z = 2 (one-sided, about 2 % of the bins): nearly all bins keep 1
    assert np.mean(grip.factors == 1.0) > 0.9 and grip.factors.min() > 0.96


def test_an_unexpected_error_on_a_stretch_lowers_the_grip_there_by_the_tightening_law():
    """Innovations with 3 m/s^2 more spread than expected on 100-150 m: sigma estimated within
    10 % (the chance allowance is small with about 500 observations per bin), factor
    1 / (1 + k sigma / (mu g)) there, elsewhere about 1."""
    rng = np.random.default_rng(1)
    cfg = GripMapConfig(sigmas=2.0, min_factor=0.5)
    grip = GripMap(300.0, True, MU_G, cfg)
    s = rng.uniform(0.0, 300.0, 30000)
    t = np.linspace(0.0, 60.0, len(s))
    stretch = (s > 100.0) & (s < 150.0)
    _observe(grip, s[~stretch], t[~stretch], 0.0, rng)
    _observe(grip, s[stretch], t[stretch], 3.0, rng)
    inside = (grip.centres_m > 100.0) & (grip.centres_m < 150.0)
    sigma = grip.sigma_mps2()
    assert np.all(np.abs(sigma[inside] - 3.0) < 0.3)
    assert np.allclose(grip.factors[inside], 1.0 / (1.0 + 2.0 * sigma[inside] / MU_G))
    assert grip.factors[inside].max() < 0.8 < 0.97 < grip.factors[~inside].min()
    assert grip.factor(125.0) == pytest.approx(float(np.mean(grip.factors[inside])), abs=0.02)
    summary = grip.summary()
    assert 100.0 < summary["min_at_m"] < 150.0 and summary["bins_below_0.95"] == inside.sum()


def test_old_evidence_is_forgotten():
    rng = np.random.default_rng(2)
    grip = GripMap(100.0, True, MU_G, GripMapConfig(memory_s=30.0))
    s = np.full(400, 52.0)
    _observe(grip, s, np.linspace(0.0, 10.0, 400), 3.0, rng)
    low = float(grip.factor(52.0))
    _observe(grip, s, np.linspace(300.0, 310.0, 400), 0.0, rng)
    assert low < 0.8 and grip.factor(52.0) > 0.95


def test_the_map_wraps_on_a_closed_track_and_copies_are_independent():
    grip = GripMap(100.0, True, MU_G)
    grip.factors[:] = 1.0
    grip.factors[0], grip.factors[-1] = 0.6, 0.8
    edge = grip.factor([0.0, 100.0, -100.0])
    assert np.allclose(edge, 0.7)  # half-way between the last and the first bin centre
    assert grip.factor(1.0e3 + 2.5) == pytest.approx(0.6)
    snap = grip.copy()
    grip.update([50.0], [1.0], [5.0], [R])
    assert snap.counts["observed"] == 0 and snap.weight.sum() == 0.0
    assert grip.counts["observed"] == 1


def test_non_finite_observations_are_counted_and_skipped():
    grip = GripMap(100.0, True, MU_G)
    grip.update([10.0, np.nan, 30.0, 40.0], [0.0, 1.0, 2.0, 3.0], [1.0, 1.0, np.inf, 1.0],
                [R, R, R, 0.0])  # fmt: skip
    assert grip.counts == {"observed": 1, "nonfinite": 3}


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="bin_m"):
        GripMapConfig(bin_m=0.0)
    with pytest.raises(ValueError, match="min_factor"):
        GripMapConfig(min_factor=1.5)
    with pytest.raises(ValueError, match="length_m"):
        GripMap(0.0, True, MU_G)


def test_the_mpc_scales_friction_usage_and_target_speed_by_the_map(params, track):
    """set_grip: the stages' friction usage factor is the map's, and the target speed in the
    tightest corner drops by about sqrt(0.7) where the map says 0.7."""
    from festgp.mpc.controller import MPCController
    from festgp.mpc.problem import IS, NW, NZ, PFRIC

    c = MPCController(params, horizon={"steps": 10, "dt_s": 0.05, "substeps": 2})
    with pytest.raises(ValueError, match="reset"):
        c.set_grip(None)
    c.reset(track)
    s_corner = float(track.s[int(np.argmax(np.abs(track.kappa)))])
    grip = GripMap(track.length, track.closed, MU_G)
    near = np.abs((grip.centres_m - s_corner + 0.5 * track.length) % track.length
                  - 0.5 * track.length) < 20.0  # fmt: skip
    grip.factors[near] = 0.7
    before = float(c.speed.profile(s_corner))
    c.set_grip(grip)
    assert float(c.speed.profile(s_corner)) / before == pytest.approx(np.sqrt(0.7), rel=0.04)
    zbar, wbar = np.zeros((11, NZ)), np.zeros((10, NW))
    zbar[:, IS] = s_corner - 25.0 + 5.0 * np.arange(11)
    pstage, _, info = c._stage_setup(zbar, wbar, track.interpolate(s_corner).xy, s_corner)
    assert np.allclose(pstage[:, PFRIC], grip.factor(zbar[1:, IS]))
    assert info["grip_factor_min"] == pytest.approx(0.7)
    c.set_grip(None)
    assert float(c.speed.profile(s_corner)) == pytest.approx(before)


def test_the_grip_map_plot_is_written(track, tmp_path):
    from festgp.sim.plots import plot_grip_map

    grip = GripMap(track.length, track.closed, MU_G)
    rng = np.random.default_rng(3)
    s = rng.uniform(0.0, track.length, 3000)
    _observe(grip, s, np.linspace(0.0, 60.0, len(s)), 0.0, rng)
    _observe(grip, np.full(300, 40.0), np.linspace(60.0, 70.0, 300), 3.0, rng)
    path = plot_grip_map(track, grip, tmp_path / "grip_map.png")
    assert path.stat().st_size > 10_000
    assert grip.summary()["min_at_m"] == pytest.approx(40.0, abs=grip.bin_m)

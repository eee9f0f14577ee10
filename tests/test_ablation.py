"""End-to-end small ablation: record -> fit -> GP -> tune -> race -> table."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from festgp.ablation.config import AblationConfig, AblationConfigError, validate


def tiny() -> AblationConfig:
    cfg = AblationConfig()
    return replace(
        cfg,
        recording=replace(cfg.recording, tracks=("trackdrive-11",), cautions=(0.7, 0.85), laps=1),
        fit=replace(cfg.fit, adam_steps=30, lbfgs_steps=0),
        gp=replace(cfg.gp, n_inducing=30, steps=100),
        race=replace(
            cfg.race,
            test_tracks=("festgp-trackdrive",),
            plants=("fest18_real",),
            seeds=(0,),
            cautions=(0.85,),
            laps=2,
        ),
        horizons_s=(0.5, 1.0),
        source="tiny",
    )


def test_overlapping_train_and_test_tracks_are_refused():
    cfg = tiny()
    bad = replace(cfg, race=replace(cfg.race, test_tracks=("trackdrive-11",)))
    with pytest.raises(AblationConfigError, match="also training"):
        validate(bad, "tiny")


def test_rules_choose_what_the_caution_scales():
    from festgp.ablation.jobs import controller_options
    from festgp.mpc.config import load_mpc_config

    old = controller_options("mpc", 0.8, None)
    assert old["reference"]["speed_caution"] == 0.8 and old["reference"]["path"] == "centre"
    assert old["calibration"] == {"mode": "off", "gp_mode": "off"} and "gp" not in old
    new = controller_options("gp-mpc", 0.7, "gp.npz", rules="default")
    assert new == {"reference": {"grip_caution": 0.7}, "gp": "gp.npz"}
    cfg = load_mpc_config("default").replace(reference=new["reference"])
    assert cfg.reference.path == "racing-line" and cfg.reference.grip_caution == 0.7
    with pytest.raises(ValueError, match="unknown ablation rules"):
        controller_options("mpc", 0.8, None, rules="fast")
    with pytest.raises(AblationConfigError, match="rules"):
        validate(replace(tiny(), rules="fast"), "tiny")


def test_gp_training_settings_are_checked():
    """The GP's velocity source, features and pair step are validated with the config."""
    from festgp.ablation.config import load_ablation_config

    racing = load_ablation_config("racing").gp
    assert racing.reference == "smoothed" and racing.step_s == 0.02 and "ddelta" in racing.features
    cfg = replace(tiny(), gp=racing)
    bad = {
        "gp.reference": replace(cfg.gp, reference="wheel_speeds"),
        "gp.features": replace(cfg.gp, features=("vx", "speed")),
        "gp.step_s": replace(cfg.gp, step_s=0.01),  # shorter than the 50 Hz grid (20 ms)
    }
    for name, gp in bad.items():
        with pytest.raises(AblationConfigError, match=name.replace(".", r"\.")):
            validate(replace(cfg, gp=gp), "tiny")


def test_gp_controllers_also_race_at_the_physics_caution():
    from festgp.ablation.pipeline import Setting, table_rows

    cfg = tiny()
    chosen = {"mpc": 0.74, "gp-mean-mpc": 0.8, "gp-mpc": 0.74}
    rows = table_rows(cfg, chosen)
    assert rows == {
        "mpc": ("mpc", (0.74, None)),
        "gp-mean-mpc": ("gp-mean-mpc", (0.8, None)),
        "gp-mpc": ("gp-mpc", (0.74, None)),
        "gp-mean-mpc@0.74": ("gp-mean-mpc", (0.74, None)),  # gp-mpc already races at 0.74
    }
    # with path margins a setting is (caution, margin): equal caution means the MPC's both
    margined = {"mpc": Setting(0.74, 1.2), "gp-mean-mpc": Setting(0.74, 1.0),
                "gp-mpc": Setting(0.74, 1.2)}  # fmt: skip
    assert table_rows(cfg, margined)["gp-mean-mpc@0.74/1.2m"] == ("gp-mean-mpc", (0.74, 1.2))
    assert "gp-mpc@0.74/1.2m" not in table_rows(cfg, margined)
    off = replace(cfg, race=replace(cfg.race, equal_caution=False))
    assert list(table_rows(off, chosen)) == ["mpc", "gp-mean-mpc", "gp-mpc"]


def test_the_racing_ablation_config_loads():
    from festgp.ablation.config import load_ablation_config

    cfg = load_ablation_config("racing")
    assert cfg.rules == "default" and cfg.race.rmse_caution in cfg.race.cautions


@pytest.mark.slow
def test_small_ablation_end_to_end(tmp_path):
    from festgp.ablation import run_ablation

    summary = run_ablation(tiny(), tmp_path, workers=2, progress=False)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["table"].keys() == summary["table"].keys() == {"mpc", "gp-mean-mpc", "gp-mpc"}
    for name, row in summary["table"].items():
        assert row["runs"] == 1 and row["failed_runs"] == 0, (name, summary["failed_runs"])
        assert row["median_lap_ratio_to_qss"] > 1.0  # never faster than the physical limit
    # the learned model predicts the test log better than the fitted physics alone
    phys = summary["table"]["mpc"]["prediction_rmse"]
    gp = summary["table"]["gp-mpc"]["prediction_rmse"]
    assert gp["vy_rmse_mps@1s"] < phys["vy_rmse_mps@1s"]
    # against the simulator's true state (no sensor noise floor) the gain is larger
    phys_t = summary["table"]["mpc"]["prediction_rmse_truth"]
    gp_t = summary["table"]["gp-mpc"]["prediction_rmse_truth"]
    assert gp_t["vy_rmse_mps@1s"] < 0.9 * phys_t["vy_rmse_mps@1s"]
    assert (
        gp_t["vy_rmse_mps@1s"] / phys_t["vy_rmse_mps@1s"]
        < gp["vy_rmse_mps@1s"] / phys["vy_rmse_mps@1s"]
    )
    assert set(summary["comparison"]["gp-mpc"]) >= {"vy_rmse_change_1s", "vy_rmse_change_1s_truth"}
    assert (tmp_path / "table.md").read_text().count("|") > 20
    # no controller beats the plant's quasi-steady ceiling, nor (beyond 1 %) its own target
    bounds = summary["lap_bounds"]
    track = bounds["tracks"]["festgp-trackdrive"]
    for name, row in summary["table"].items():
        lap = row["median_lap_ratio_to_qss"]
        assert track["ceiling"][name] < track["targets"][name] <= 1.01 * lap, (name, track)
        assert bounds["achieved"][name]["festgp-trackdrive"] == pytest.approx(lap)
    assert "ceiling (the plant's steady-state grip" in (tmp_path / "table.md").read_text()
    assert (tmp_path / "ablation.png").stat().st_size > 10_000
    assert (
        summary["training_pipeline_s"] > 0
        and summary["fit"]["val_loss"] <= summary["fit"]["val_loss_nominal"]
    )


def test_gp_training_presets_are_the_configs_settings():
    """festgp.gp.data.TRAINING_PRESETS (what make bench and experiments/gp_targets.py train
    with) are the ablation's default and racing.yaml's GP settings."""
    from festgp.ablation.config import GPTraining, load_ablation_config
    from festgp.gp.data import TRAINING_PRESETS

    def key(g):
        return (g.reference, g.rate_hz, g.step_s, tuple(g.features))

    assert key(GPTraining()) == key(TRAINING_PRESETS["slam-10Hz"])
    assert key(load_ablation_config("default").gp) == key(TRAINING_PRESETS["slam-10Hz"])
    racing = load_ablation_config("racing").gp
    assert key(racing) == key(TRAINING_PRESETS["smoothed-0.02s+ddelta"])

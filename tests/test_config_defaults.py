"""Each default in one place: MPCConfig() is the shipped default.yaml, the controller node's
parameters are LoopConfig's and CanConfig's defaults, and choices are checked with one error that
names the file (or option), the field, the value and the allowed choices."""

from __future__ import annotations

import dataclasses
import enum
import re
import typing
from pathlib import Path

import pytest

from festgp.can.bus import CanConfig
from festgp.errors import InputFileError
from festgp.mpc import choices as mpc_choices
from festgp.mpc.config import MPC_DIR, MPCConfig, MPCConfigError, load_mpc_config
from festgp.onboard.loop import LoopConfig
from festgp.track.qss import GG_ELLIPSE
from festgp.yamlconfig import build, build_flat, choices, flat_defaults, safe_load

REPO = Path(__file__).resolve().parents[1]


def _leaves(obj, prefix=""):
    """``{dotted field: value}`` of a nested dataclass."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(_leaves(value, f"{prefix}{f.name}."))
        elif f.name != "source":
            out[f"{prefix}{f.name}"] = value
    return out


def _choice_fields(cls, prefix=""):
    """``[(dotted field, choices)]`` of every Literal / Enum field of a nested dataclass."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out += _choice_fields(tp, f"{prefix}{f.name}.")
        elif (options := choices(tp)) is not None:
            out.append((f"{prefix}{f.name}", options))
    return out


# --- MPC -------------------------------------------------------------------------------------


def test_mpc_dataclass_defaults_are_the_shipped_yaml():
    loaded, default = _leaves(load_mpc_config("default")), _leaves(MPCConfig())
    differ = {k: (default[k], loaded[k]) for k in default if default[k] != loaded[k]}
    assert not differ, f"MPCConfig() vs data/mpc/default.yaml (default, yaml): {differ}"
    assert dataclasses.replace(load_mpc_config("default"), source="") == MPCConfig()


def test_an_mpc_file_only_overrides(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("delay: {mode: none}\nconstraints: {accel_max_mps2: 7.5}\n")
    mine, default = _leaves(load_mpc_config(path)), _leaves(load_mpc_config("default"))
    changed = {k for k in default if mine[k] != default[k]}
    assert changed == {"delay.mode", "constraints.accel_max_mps2"}


def test_every_mpc_choice_field_is_a_literal_checked_on_load(tmp_path):
    fields = dict(_choice_fields(MPCConfig))
    assert {"model", "delay.mode", "solver.feedback", "reference.gg_ellipse"} <= set(fields)
    assert typing.get_args(mpc_choices.GGEllipse) == GG_ELLIPSE
    for name, options in fields.items():
        *sections, key = name.split(".")
        text = f"{key}: sometimes\n"
        for section in reversed(sections):
            text = f"{section}: {{{text.strip()}}}\n"
        path = tmp_path / "bad.yaml"
        path.write_text(text)
        with pytest.raises(MPCConfigError) as err:
            load_mpc_config(path)
        msg = str(err.value)
        assert str(path) in msg and f"'{name}'" in msg and "'sometimes'" in msg, msg
        assert str(list(options)) in msg, msg


def test_a_bad_choice_given_in_code_blames_the_options_not_the_file():
    cfg = load_mpc_config("default")
    with pytest.raises(MPCConfigError) as err:
        cfg.replace(delay={"mode": "sometimes"})
    msg = str(err.value)
    assert "default.yaml" not in msg and "<options>" in msg
    assert "delay.mode" in msg and "['predict', 'nth-command', 'none']" in msg
    assert cfg.replace(delay={"mode": "none"}).delay.mode == "none"


def test_cli_delay_option_names_itself_and_its_choices(tmp_path):
    from typer.testing import CliRunner

    from festgp.cli import app

    out = tmp_path / "out"
    args = ["sim", "--controller", "mpc", "--delay", "sometimes", "--out", str(out)]
    res = CliRunner().invoke(app, args, env={"COLUMNS": "200"})
    text = " ".join(re.sub("[│╭╮╰╯─]", " ", res.output).split())
    assert res.exit_code == 2, res.output
    assert "'--delay'" in text and "'sometimes'" in text, text
    assert all(f"'{c}'" in text for c in typing.get_args(mpc_choices.DelayMode)), text
    assert "default.yaml" not in text and not out.exists()


# --- the loader ------------------------------------------------------------------------------


class _Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclasses.dataclass(frozen=True)
class _Paint:
    colour: _Colour = _Colour.RED
    finish: typing.Literal["matt", "gloss"] = "matt"
    coats: int = 2


def test_enum_and_literal_fields_from_yaml(tmp_path):
    path = tmp_path / "paint.yaml"
    assert build(_Paint, {"colour": "blue"}, path, InputFileError).colour is _Colour.BLUE
    with pytest.raises(InputFileError, match=r"'colour'.*\['red', 'blue'\], got 'green'"):
        build(_Paint, {"colour": "green"}, path, InputFileError)
    with pytest.raises(InputFileError, match=r"'finish'.*\['matt', 'gloss'\], got 1"):
        build(_Paint, safe_load("finish: 1"), path, InputFileError)
    assert flat_defaults(_Paint, "p_") == {"p_colour": "red", "p_finish": "matt", "p_coats": 2}


def test_flat_views_name_nested_fields_and_check_values():
    flat = flat_defaults(LoopConfig)
    assert flat["pose_timeout_s"] == LoopConfig().pose_timeout_s
    assert flat["lateral_kf.position_noise_m"] == LoopConfig().lateral_kf.position_noise_m
    assert build_flat(LoopConfig, flat, "params", InputFileError) == LoopConfig()
    changed = build_flat(LoopConfig, {"lateral_kf.max_step_s": 0.3}, "params", InputFileError)
    assert changed.lateral_kf.max_step_s == 0.3 and changed.pose_timeout_s == 0.35
    with pytest.raises(InputFileError, match=r"field 'can_watchdog_s': expected a number"):
        build_flat(CanConfig, {"watchdog_s": "fast"}, "params", InputFileError, where="can_")
    assert "can_bus_kwargs" not in flat_defaults(CanConfig, "can_")  # not a ROS type


# --- the controller node ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def node_module():
    pytest.importorskip("rclpy", reason="ROS 2 Jazzy (rclpy) is not installed")
    from festgp.ros import controller_node

    return controller_node


def _node(node_module, args=(), overrides=()):
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["festgp-controller-node", *args] if args else None)
    node = node_module.ControllerNode(context=ctx, parameter_overrides=list(overrides))
    return ctx, node


def test_node_parameters_are_the_dataclass_defaults(node_module):
    import rclpy

    ctx, node = _node(node_module)
    try:
        loop, can_cfg = node.configs()
        assert loop == LoopConfig()
        expected = CanConfig(send_rate_hz=2.0 * loop.rate_hz, safe_stop_decel_mps2=4.0)
        assert can_cfg == expected and can_cfg.safe_stop_decel_mps2 == loop.safe_decel_mps2
        # a CanConfig built without the node brakes as hard as the loop's safe command
        assert CanConfig().safe_stop_decel_mps2 == LoopConfig().safe_decel_mps2
        for name, value in node_module.LOOP_PARAMETERS.items():
            assert node.get_parameter(name).value == value
        assert node.get_parameter("can_watchdog_s").value == CanConfig().watchdog_s
        assert node.get_parameter("safe_decel_mps2").value == LoopConfig().safe_decel_mps2
        declared = set(node_module.PARAMETERS)
        assert {"can_interface", "can_channel", "can_bitrate", "can_watchdog_s"} <= declared
        assert not {"can_send_rate_hz", "can_safe_stop_decel_mps2", "can_watch_state"} & declared
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_car_params_file_sets_only_what_differs(node_module):
    import rclpy
    from rclpy.parameter import Parameter

    params_file = REPO / "data" / "ros" / "controller.yaml"
    ctx, node = _node(
        node_module,
        ["--ros-args", "--params-file", str(params_file)],
        [Parameter("pose_timeout_s", value=0.5), Parameter("lateral_kf.max_step_s", value=0.3)],
    )
    try:
        loop, can_cfg = node.configs()
        assert (can_cfg.interface, can_cfg.channel) == ("socketcan", "can0")
        assert can_cfg.watchdog_s == CanConfig().watchdog_s
        assert loop.pose_timeout_s == 0.5 and loop.lateral_kf.max_step_s == 0.3
        assert node.get_parameter("autostart").value is True
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_ros_params_files_name_declared_parameters_only(node_module):
    from festgp.ros.sim_bridge import BRIDGE_PARAMETERS

    declared = {"festgp_controller": node_module.PARAMETERS, "festgp_sim": BRIDGE_PARAMETERS}
    files = sorted((REPO / "data" / "ros").glob("*.yaml"))
    assert files
    for path in files:
        for node_name, section in safe_load(path.read_text()).items():
            params = section["ros__parameters"]
            unknown = set(params) - set(declared[node_name])
            assert not unknown, f"{path.name}: {node_name} has no parameters {unknown}"
            for key, value in params.items():
                assert type(value) is type(declared[node_name][key]), (path.name, key)


def test_mpc_files_in_data_load():
    for path in sorted(MPC_DIR.glob("*.yaml")):
        assert load_mpc_config(path).source == str(path.resolve())

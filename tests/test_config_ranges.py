"""Out-of-range settings are config errors that name the key and its valid range, decided
before the simulator allocates anything."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from pcslam import ConfigError, PcslamError, WorldError
from pcslam.cli import main
from pcslam.config import (
    FollowerConfig,
    PcslamConfig,
    RobotConfig,
    config_from_dict,
    load_config,
    override,
)
from pcslam.simulate.robot import PurePursuit


@pytest.mark.parametrize(
    ("data", "key", "valid"),
    [
        ({"seed": -1}, "seed", ">= 0 and <= 9223372036854775807"),
        ({"robot": {"max_speed": float("inf")}}, "robot.max_speed", "> 0 and <= 10"),
        ({"robot": {"max_speed": 1e300}}, "robot.max_speed", "> 0 and <= 10"),
        ({"simulate": {"duration": float("nan")}}, "simulate.duration", "> 0"),
        ({"simulate": {"max_duration": 1e10}}, "simulate.max_duration", "> 0 and <= 86400"),
        ({"lasers": {"horizontal": {"rate_hz": 1e-300}}}, "rate_hz", ">= 0.01 and <= 1000"),
        ({"dataset": {"corrupt": {"seed": -5}}}, "dataset.corrupt.seed", ">= 0"),
        ({"dataset": {"carmen": {"scan_period": 0}}}, "dataset.carmen.scan_period", "> 0"),
        ({"world": {"seed": -2}}, "world.seed", ">= 0"),
    ],
)
def test_out_of_range_values_name_the_key_and_the_valid_range(data, key, valid):
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, "my.yaml")
    text = str(info.value)
    assert f"{key}: " in text and f"(valid: {valid}" in text
    assert text.startswith("my.yaml: invalid configuration") and "\n" not in text


def test_a_duration_beyond_max_duration_is_refused_before_simulating():
    with pytest.raises(ConfigError, match=r"duration 1e\+10 s is beyond max_duration 3600 s"):
        override(PcslamConfig(), simulate={"duration": 1e10})
    # Raised, the limit admits it.
    cfg = override(PcslamConfig(), simulate={"duration": 7200, "max_duration": 7200})
    assert cfg.simulate.duration == 7200


@pytest.mark.parametrize(
    ("options", "key"),
    [
        (["--duration", "inf"], "simulate.duration"),
        (["--duration", "1e10"], "max_duration"),
        (["--duration", "2", "--seed", "-1"], "seed"),
    ],
)
def test_simulate_with_out_of_range_options_exits_1(tmp_path, capsys, options, key):
    out = tmp_path / "run.mcap"
    assert main(["simulate", "corridor_loop", "-o", str(out), *options]) == 1
    err = capsys.readouterr().err
    assert key in err and "Traceback" not in err and "Error:" not in err
    assert not out.exists()


def test_an_infinite_speed_in_a_config_file_exits_1(tmp_path, capsys):
    cfg = tmp_path / "fast.yaml"
    cfg.write_text("robot:\n  max_speed: .inf\n")
    out = tmp_path / "run.mcap"
    assert main(["simulate", "corridor_loop", "-o", str(out), "-c", str(cfg)]) == 1
    err = capsys.readouterr().err
    assert "robot.max_speed" in err and "finite" in err and "Traceback" not in err
    assert not out.exists()


def test_drive_refuses_a_duration_beyond_its_limit():
    robot = PurePursuit(RobotConfig(), FollowerConfig())
    route = np.array([[5.0, 0.0], [5.0, 5.0], [0.0, 0.0]])
    with pytest.raises(PcslamError, match="not within"):
        robot.drive(np.zeros(3), route, dt=0.025, duration=1e10, max_duration=3600)


def test_a_closed_route_without_length_is_an_error_not_a_billion_laps():
    robot = PurePursuit(RobotConfig(), FollowerConfig())
    with pytest.raises(WorldError, match="no lap to drive"):
        robot.drive(np.zeros(3), np.array([[0.01, 0.0]]), dt=0.025, duration=60)


def test_a_duration_beyond_an_open_route_is_clamped_with_a_warning(caplog):
    robot = PurePursuit(RobotConfig(), FollowerConfig())
    with caplog.at_level(logging.WARNING, logger="pcslam.simulate.robot"):
        traj = robot.drive(np.zeros(3), np.array([[3.0, 0.0]]), dt=0.025, duration=60)
    assert traj.finished and traj.duration < 60
    (w,) = caplog.records
    assert "before simulate.duration (60 s)" in w.getMessage()
    assert f"{traj.duration:.3f} s" in w.getMessage()


def test_a_yaml_error_is_one_line_with_its_place(tmp_path):
    # Found by tests/test_fuzz.py: PyYAML's message quotes the input over several lines.
    path = tmp_path / "cut.yaml"
    path.write_text("seed: 0\nworld:\n  name: office\n  p")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    assert "\n" not in text and "line 4, column" in text and str(path) in text

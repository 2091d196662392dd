"""The command line: exit codes, messages, and the files each command writes."""

import json

import numpy as np
import pytest
import yaml

from pcslam.cli import main


def test_help_lists_commands_with_examples(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for cmd in ("worlds", "world", "simulate", "run", "config"):
        assert cmd in text
    assert "pcslam simulate office -o run.mcap" in text


def test_python_dash_m_pcslam_is_the_command():
    import os
    import subprocess
    import sys
    from pathlib import Path

    import pcslam

    root = str(Path(pcslam.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-m", "pcslam", "run", "--help"], capture_output=True, text=True, env=env
    )
    assert done.returncode == 0, done.stderr
    assert "--formats" in done.stdout and "export.formats" in done.stdout


def test_import_open3d_through_pcslam():
    from pcslam._open3d import open3d

    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh.create_box(1.0, 2.0, 3.0)
    assert np.allclose(mesh.get_max_bound(), [1.0, 2.0, 3.0])


def test_config_dump_round_trips(tmp_path, capsys):
    path = tmp_path / "cfg.yaml"
    assert main(["config", "dump", "-o", str(path)]) == 0
    data = yaml.safe_load(path.read_text())
    assert data["lasers"]["horizontal"]["fov_deg"] == 270.0
    data["seed"] = 7
    path.write_text(yaml.safe_dump(data))
    capsys.readouterr()
    assert main(["config", "dump", "--config", str(path)]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["seed"] == 7


def test_bad_config_exits_1_with_message_and_no_traceback(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("robot:\n  max_speed: -1\n  wheel_radus: 0.1\n")
    assert main(["config", "dump", "--config", str(path)]) == 1
    err = capsys.readouterr().err
    assert "robot.max_speed" in err and "robot.wheel_radus" in err
    assert "Traceback" not in err
    assert main(["config", "dump", "--config", str(tmp_path / "missing.yaml")]) == 1
    assert "not found" in capsys.readouterr().err


def test_benchmark_overrides_parse_as_yaml_and_bad_ones_say_the_form():
    from pcslam import ConfigError
    from pcslam.config import PcslamConfig, override, parse_assignments

    sections = parse_assignments(
        [
            "experimental.scan_matching.source_means=true",
            "experimental.slam.association.line_sigma_floor=[0.0006,0.0003]",
            "experimental.slam.association.gate_new=0.999",
            "seed=3",
        ]
    )
    cfg = override(PcslamConfig(), sections)
    assert cfg.experimental.scan_matching.source_means is True and cfg.seed == 3
    gates = cfg.experimental.slam.association
    assert gates.line_sigma_floor == (0.0006, 0.0003) and gates.gate_new == 0.999
    for bad in ("experimental.scan_matching.source_means", "icp.=1", "slam.gate_new=[1,"):
        with pytest.raises(ConfigError, match="KEY=VALUE|not valid YAML"):
            parse_assignments([bad])


def test_unknown_world_exits_1(capsys, tmp_path):
    assert main(["world", "show", "atlantis", "-o", str(tmp_path / "a.png")]) == 1
    err = capsys.readouterr().err
    assert "atlantis" in err and "office" in err
    assert not (tmp_path / "a.png").exists()


def test_worlds_lists_generators_and_bundled(capsys):
    assert main(["worlds"]) == 0
    text = capsys.readouterr().out
    for name in ("office", "corridor_loop", "mine", "random"):
        assert name in text


def test_world_show_and_export(tmp_path):
    png = tmp_path / "top.png"
    assert main(["world", "show", "random", "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ply = tmp_path / "w.ply"
    assert main(["world", "export", "random", "-o", str(ply)]) == 0
    import trimesh

    from pcslam.config import WorldConfig
    from pcslam.worlds import get_world

    mesh = trimesh.load(ply, force="mesh")
    ref = get_world(WorldConfig(name="random"), 0).mesh
    assert len(mesh.faces) == len(ref.faces)
    assert np.allclose(mesh.bounds, ref.bounds, atol=1e-6)
    assert main(["world", "export", "random", "-o", str(tmp_path / "w.xyz")]) == 1


def test_simulate_writes_a_readable_bag(tmp_path):
    bag = tmp_path / "run.mcap"
    assert main(["simulate", "random", "-o", str(bag), "--duration", "3", "--seed", "2"]) == 0
    assert (bag / "metadata.yaml").is_file()
    from pcslam.config import DatasetConfig
    from pcslam.datasets import BagDataset

    ds = BagDataset(bag, DatasetConfig())
    assert ds.info.n_scans == 120  # 3 s at 40 Hz
    assert ds.info.has_truth and ds.info.has_vertical
    assert ds.info.metadata["seed"] == 2
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())


@pytest.mark.parametrize("argv", [["simulate", "--duration", "-3"], ["run", "--seed", "x"]])
def test_bad_options_exit_nonzero(argv, capsys):
    assert main(argv) != 0


def test_slam_command_writes_its_files(tmp_path):
    bag = tmp_path / "run.mcap"
    assert main(["simulate", "random", "-o", str(bag), "--duration", "4"]) == 0
    out = tmp_path / "slam"
    assert main(["slam", str(bag), "-o", str(out)]) == 0
    for name in (
        "trajectory.tum",
        "trajectory.kitti",
        "landmarks.json",
        "slam_log.npz",
        "config.yaml",
        "events.json",
    ):
        assert (out / name).is_file(), name
    from pcslam.io import read_tum

    stamps, poses = read_tum(out / "trajectory.tum")
    assert stamps.size == 160
    kitti = np.loadtxt(out / "trajectory.kitti")
    assert kitti.shape == (160, 12)
    assert np.allclose(kitti[:, 3], poses[:, 0]) and np.allclose(kitti[:, 7], poses[:, 1])
    lms = json.loads((out / "landmarks.json").read_text())["landmarks"]
    assert lms and {"id", "type", "params", "covariance", "times_seen"} <= set(lms[0])
    with np.load(out / "slam_log.npz", allow_pickle=False) as log:
        assert log["poses"].shape == (160, 3) and log["covs"].shape == (160, 3, 3)


def test_slam_on_a_missing_bag_exits_1(tmp_path, capsys):
    assert main(["slam", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "nope.mcap" in err and "Traceback" not in err

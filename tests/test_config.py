"""The configuration a user reads: the user-facing keys and their descriptions, the
experimental section, 'auto' resolved in one place, and old files through the migration."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError

from pcslam import ConfigError
from pcslam.cli import main
from pcslam.config import (
    MOVED,
    MOVED_VALUES,
    PcslamConfig,
    SlamSettings,
    config_from_dict,
    dump_config,
    load_config,
    override,
    parse_assignments,
)

REPO = Path(__file__).resolve().parents[1]

#: The most keys `pcslam config dump` may show (the user-facing sections).
USER_KEYS_MAX = 80


def _leaves(data: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in data.items():
        if isinstance(value, dict) and key != "params":  # world.params is one setting
            out += _leaves(value, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}")
    return out


def _get(data: dict, dotted: str):
    for part in dotted.split("."):
        data = data[part]
    return data


def _nested(dotted: str, value) -> dict:
    *parents, name = dotted.split(".")
    out = {name: value}
    for part in reversed(parents):
        out = {part: out}
    return out


def test_dump_shows_the_user_keys_each_with_its_description(capsys):
    assert main(["config", "dump"]) == 0
    text = capsys.readouterr().out
    data = yaml.safe_load(text)
    keys = _leaves(data)
    assert "experimental" not in data
    assert 60 < len(keys) <= USER_KEYS_MAX
    # every key line has its description as a comment right above it
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if ":" in line and not line.lstrip().startswith("#") and not line.endswith(":"):
            assert lines[i - 1].lstrip().startswith("# "), line
    # what it shows loads back to the defaults
    assert config_from_dict(data) == PcslamConfig()


def test_dump_all_adds_the_experimental_section_and_round_trips(capsys):
    assert main(["config", "dump", "--all"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert set(data["experimental"]) >= {"slam", "scan_matching", "features", "loops"}
    assert len(_leaves(data)) > 2 * USER_KEYS_MAX
    assert data == PcslamConfig().model_dump(mode="json")
    for model in (PcslamConfig,):
        undescribed = [k for k in _described(model) if not k[1]]
        assert not undescribed, undescribed


def _described(model, prefix=""):
    """(dotted key, description) of every leaf field of ``model``."""
    out = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and hasattr(ann, "model_fields"):
            out += _described(ann, f"{prefix}{name}.")
        else:
            out.append((f"{prefix}{name}", info.description))
    return out


def test_dump_keeps_auto_and_the_settings_resolve_it_once():
    cfg = PcslamConfig()
    dumped = yaml.safe_load(dump_config(cfg, experimental=True))
    assert dumped["experimental"]["slam"]["motion"]["alpha_trans"] == "auto"
    assert dumped["experimental"]["slam"]["schedule"]["step_period"] == "auto"
    settings = SlamSettings.resolve(cfg)
    assert isinstance(settings.motion.alpha_trans, float)
    assert isinstance(settings.schedule.step_period, float)
    wheels = SlamSettings.resolve(override(cfg, {"slam.odometry": "wheels"}))
    assert wheels.schedule.step_period == 0.0 < settings.schedule.step_period
    assert wheels.motion.alpha_trans > settings.motion.alpha_trans


def test_an_old_key_loads_where_it_moved_with_a_warning_naming_both(tmp_path, caplog):
    old = tmp_path / "old.yaml"
    old.write_text("slam:\n  icp_pose_jitter: 2.5\n  odometry: wheels\n")
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        cfg = load_config(old)
    assert cfg.experimental.slam.fusion.pose_jitter == 2.5 and cfg.slam.odometry == "wheels"
    (msg,) = [r.getMessage() for r in caplog.records]
    assert "slam.icp_pose_jitter is now experimental.slam.fusion.pose_jitter" in msg
    assert str(old) in msg and "update the file" in msg
    new = tmp_path / "new.yaml"
    new.write_text(
        "slam:\n  odometry: wheels\nexperimental:\n  slam:\n    fusion:\n      pose_jitter: 2.5\n"
    )
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        assert load_config(new) == cfg
    assert not caplog.records


def test_old_keys_in_overrides_move_as_a_files_do(caplog):
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        cfg = override(PcslamConfig(), parse_assignments(["icp.cov_scale=1", "slam.workers=1"]))
    assert cfg.experimental.scan_matching.cov_scale == 1.0 and cfg.slam.workers == 1
    (msg,) = [r.getMessage() for r in caplog.records]
    assert "icp.cov_scale is now experimental.scan_matching.cov_scale" in msg


def test_the_known_association_moved_to_an_experimental_switch(caplog):
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        cfg = config_from_dict({"slam": {"association": "known"}})
    assert cfg.experimental.slam.association.known and cfg.slam.association == "nn"
    assert "experimental.slam.association.known" in caplog.text
    # jcbb is no old value: it stays
    assert config_from_dict({"slam": {"association": "jcbb"}}).slam.association == "jcbb"


def test_an_old_key_beside_its_new_one_is_an_error_naming_both():
    data = {"slam": {"icp_model": "increment"}}
    data["experimental"] = {"slam": {"fusion": {"model": "pose"}}}
    with pytest.raises(ConfigError, match="slam.icp_model is now experimental.slam.fusion.model"):
        config_from_dict(data, "both.yaml")


def test_a_key_neither_old_nor_new_names_the_sections_keys():
    with pytest.raises(ConfigError) as info:
        config_from_dict({"slam": {"alpha_tran": 0.1}}, "typo.yaml")
    text = str(info.value)
    assert "slam.alpha_tran: not a setting" in text
    assert "odometry, backend, association, promote_after, workers" in text
    assert "did you mean experimental.slam.motion.alpha_trans" in text
    assert "\n" not in text


@pytest.mark.parametrize("old", sorted(MOVED))
def test_every_moved_key_lands_on_a_setting_with_its_value(old):
    """The table's old key, given the value its new key holds by default, loads to the
    defaults; a section moves with every key it had."""
    new = MOVED[old]
    defaults = PcslamConfig().model_dump(mode="json")
    value = _get(defaults, new)
    assert config_from_dict(_nested(old, value)) == PcslamConfig()
    assert old.split(".")[0] not in ("experimental",)
    with pytest.raises(ValidationError):  # the old key is no setting of the new schema
        PcslamConfig.model_validate(_nested(old, value))


def test_value_moves_land_on_a_setting():
    for (old, value), (new, new_value) in MOVED_VALUES.items():
        assert _get(config_from_dict(_nested(old, value)).model_dump(), new) == new_value


def test_the_example_configs_load_in_the_current_keys(caplog):
    """Every file in configs/ loads without a migration warning: a configuration, or a
    batch spec (its runs' configurations built)."""
    from pcslam.batch.spec import expand, read_spec

    files = sorted((REPO / "configs").glob("*.yaml"))
    assert files
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        for f in files:
            if "inputs" in yaml.safe_load(f.read_text()):
                assert expand(read_spec(f), f, REPO / "runs" / "never-written")
            else:
                load_config(f)
    assert not caplog.records


def test_dump_of_an_old_file_writes_it_in_the_new_keys(tmp_path, capsys):
    old = tmp_path / "old.yaml"
    old.write_text("slam:\n  icp_model: increment\ndataset:\n  corrupt_odometry: true\n")
    out = tmp_path / "new.yaml"
    assert main(["config", "dump", "--all", "-c", str(old), "-o", str(out)]) == 0
    assert "icp_model is now experimental.slam.fusion.model" in capsys.readouterr().err
    data = yaml.safe_load(out.read_text())
    assert data["experimental"]["slam"]["fusion"]["model"] == "increment"
    assert data["dataset"]["corrupt"]["enabled"] is True
    assert load_config(out) == load_config(old)


def test_the_configuration_reference_is_generated_from_the_models():
    """docs/configuration.md is what scripts/make_config_docs.py writes from the models:
    a description changed in pcslam/config.py without the docs regenerated fails here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_config_docs", REPO / "scripts" / "make_config_docs.py"
    )
    docs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(docs)
    assert docs.main(["--check"]) == 0, "run python scripts/make_config_docs.py"
    text = docs.render()
    for key, description in _described(PcslamConfig):
        described = " ".join(description.split()).replace("|", "\\|")
        assert f"`{key.rsplit('.', 1)[-1]}`" in text and described in text


def test_the_association_option_sets_the_known_switch_or_the_method():
    """``--association known`` is the experimental switch (a config's or the option's);
    nn or jcbb sets the method and clears the switch a config file set."""
    from pcslam.cli import _slam_overrides

    known = _slam_overrides(PcslamConfig(), association="known")
    assert known.experimental.slam.association.known and known.slam.association == "nn"
    jcbb = _slam_overrides(known, association="jcbb")
    assert jcbb.slam.association == "jcbb" and not jcbb.experimental.slam.association.known
    assert _slam_overrides(known) == known
    corrupt = _slam_overrides(PcslamConfig(), corrupt=True, odometry="wheels")
    assert corrupt.dataset.corrupt.enabled and corrupt.slam.odometry == "wheels"

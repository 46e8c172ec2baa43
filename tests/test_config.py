"""config.yaml is valid, and bad values stop with the file, the field and the reason."""
import subprocess
import sys

import pytest

from app.config import DEFAULT_CONFIG, ConfigError, load_config


def test_default_config_has_paper_defaults():
    cfg = load_config()
    assert cfg.detector.confidence == 0.9
    assert cfg.servo.discontinuity_px == 150
    assert cfg.servo.max_missing == 20
    assert cfg.vs_learning.alpha == 0.5
    assert cfg.depth.stop_m == 0.2
    assert cfg.grasp.above_m == 0.16
    assert cfg.robot.hand_camera.fx == 205.5


def test_override_applies():
    cfg = load_config(overrides=["vs_learning.alpha=0.3"])
    assert cfg.vs_learning.alpha == 0.3


@pytest.mark.parametrize("override, field", [
    ("detector.confidence=1.5", "detector.confidence"),
    ("detector.track_confidence=0.95", "track_confidence"),
    ("servo.max_missing=0", "servo.max_missing"),
    ("robot.kind=roomba", "robot.kind"),
    ("servo.typo_field=3", "servo.typo_field"),
    ("robot.topics.odom=/hsrb/odom", "robot.topics.odom"),
])
def test_bad_value_names_field(override, field):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert field in str(err.value)
    assert str(DEFAULT_CONFIG) in str(err.value)


def test_bad_config_file_names_file_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("depth:\n  stop_m: -1\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: depth.stop_m: .*greater than 0"):
        load_config(bad)


def test_cli_bad_config_exits_with_message(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sim:\n  mode: sometimes\n")
    proc = subprocess.run([sys.executable, "-m", "app.cli", "--config", str(bad), "bench", "odmd"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "sim.mode" in proc.stderr and "bad.yaml" in proc.stderr


def test_the_simulator_reads_only_its_own_sections(tmp_path):
    """The simulator process validates robot, zenoh and sim, and nothing of the application's schema."""
    from sim_driver.config import load_node_config

    app_typo = tmp_path / "app_typo.yaml"
    app_typo.write_text("servo:\n  typo_field: 3\nsim:\n  seed: 4\n")
    assert load_node_config(app_typo).sim.seed == 4
    with pytest.raises(ConfigError, match="servo.typo_field"):
        load_config(app_typo)
    bad_sim = tmp_path / "bad_sim.yaml"
    bad_sim.write_text("servo:\n  typo_field: 3\nsim:\n  physics_hz: -1\n")
    proc = subprocess.run([sys.executable, "-m", "sim_driver", "--config", str(bad_sim)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "sim.physics_hz" in proc.stderr and "bad_sim.yaml" in proc.stderr and "servo" not in proc.stderr

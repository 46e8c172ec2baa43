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
    ("robot.topics.odom=hsrb/*", "robot.topics.odom"),            # a zenoh wildcard: many topics
    ("robot.topics.joint_states=hsrb//joint_states", "robot.topics.joint_states"),
    ("robot.topics.odom=hsrb/2odom", "robot.topics.odom"),
    ("robot.namespace=bot$1", "robot.namespace"),
    ("robot.hand_camera.cx=.nan", "robot.hand_camera.cx"),
    ("robot.control.rate_hz=.inf", "robot.control.rate_hz"),
    ("sim.max_speed=.inf", "sim.max_speed"),
    ("tfod.seconds_per_box=.inf", "tfod.seconds_per_box"),
    ("servo.max_missing=true", "servo.max_missing"),              # a boolean is not the number 1
    ("depth.speed_m_s=false", "depth.speed_m_s"),
    ("zenoh.endpoint=tcp/not-a-host", "zenoh.endpoint"),          # no port
    ("zenoh.endpoint=tcp/[zz]:7447", "zenoh.endpoint"),
    ("zenoh.endpoint=tcp/bad..host:7447", "zenoh.endpoint"),
    ("zenoh.endpoint=tcp/127.0.0.1:99999", "zenoh.endpoint"),
    ("annotation.token=short", "annotation.token"),
    ("robot.link_lost_s=6", "link_lost_s"),          # the leaves would time out before the mission paused
])
def test_bad_value_names_field(override, field):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert field in str(err.value)
    assert str(DEFAULT_CONFIG) in str(err.value)


@pytest.mark.parametrize("override", ["vs_learning.alpha=[", "vs_learning.alpha={a:", "servo.gain=\"x"])
def test_a_yaml_error_in_an_override_is_one_line_naming_the_field(override):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert "--set" in str(err.value) and override.split("=")[0] in str(err.value) and "not valid YAML" in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("make, text", [
    (lambda d: d, "is a directory"),
    (lambda d: (d / "bin.yaml").write_bytes(b"sim:\n  scene: \xff\xfe\n") and d / "bin.yaml", "not UTF-8"),
    (lambda d: (d / "bad.yaml").write_text("sim: [\n") and d / "bad.yaml", "not valid YAML"),
])
def test_an_unreadable_config_file_is_one_line_and_exit_2(tmp_path, make, text):
    path = make(tmp_path)
    with pytest.raises(ConfigError, match=text) as err:
        load_config(path)
    assert "\n" not in str(err.value)
    proc = subprocess.run([sys.executable, "-m", "app.cli", "--config", str(path), "bench", "odmd"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and text in proc.stderr and "Traceback" not in proc.stderr


def test_good_values_still_pass():
    cfg = load_config(overrides=["robot.namespace=bot_1", "zenoh.endpoint=tcp/[::1]:7447",
                                 "zenoh.endpoint=tcp/robot-1.local:7447", "annotation.token=Xq3v9LrT2mKp7WzA",
                                 "servo.max_missing=3"])
    assert cfg.zenoh.endpoint == "tcp/robot-1.local:7447" and cfg.servo.max_missing == 3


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

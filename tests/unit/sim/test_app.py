"""The sim shell's configuration (no process, no sockets)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.sim.app import build_parser, main, make_config


def conf(*argv):
    return make_config(build_parser().parse_args(list(argv)))


def test_instance_ports_and_identity_like_px4_sitl():
    c = conf()
    assert (c.bind_port, c.target_port, c.target_host, c.sysid, c.compid) == (14580, 14540, "127.0.0.1", 1, 1)
    c = conf("--instance", "2")
    assert (c.bind_port, c.target_port, c.sysid) == (14582, 14542, 3)
    c = conf("--instance", "2", "--mavlink-bind-port", "20000", "--mavlink-target-port", "20001",
             "--mavlink-host", "10.0.0.5")
    assert (c.bind_port, c.target_port, c.target_host) == (20000, 20001, "10.0.0.5")
    assert conf().params.boot_arming_delay_s == 5.0
    assert conf("--boot-arming-delay-s", "0.5").params.boot_arming_delay_s == 0.5


def test_params_file_and_flags(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("imu_hz = 500\nboot_arming_delay_s = 1.0\n[px4]\nCOM_OF_LOSS_T = 0.4\n")
    c = conf("--params", str(f))
    assert c.params.imu_hz == 500 and c.params.px4["COM_OF_LOSS_T"] == 0.4 and c.params.boot_arming_delay_s == 1.0
    c = conf("--params", str(f), "--imu-hz", "1000", "--boot-arming-delay-s", "2")
    assert c.params.imu_hz == 1000 and c.params.boot_arming_delay_s == 2.0
    with pytest.raises(ValueError):
        conf("--imu-hz", "5000")
    with pytest.raises(ValueError):
        conf("--instance", "-1")
    with pytest.raises(ValueError):
        conf("--noise", "nan")


def test_config_errors_exit_2_naming_the_setting(tmp_path, capsys):
    assert main(["--vehicle", "a/b"]) == 2  # the runtime's ConfigError, not a traceback
    assert "vehicle" in capsys.readouterr().err
    f = tmp_path / "bad.toml"
    f.write_text('mass_kg = "x"\n')
    assert main(["--params", str(f)]) == 2
    err = capsys.readouterr().err
    assert "mass_kg: expected a number" in err and "bad.toml" in err
    f.write_text("[px4]\nCOM_OF_LOSS_T = -inf\n")
    assert main(["--params", str(f)]) == 2
    assert "COM_OF_LOSS_T: expected a finite number" in capsys.readouterr().err
    f.write_text("mass_kg = \n")  # not TOML
    assert main(["--params", str(f)]) == 2
    assert main(["--params", str(tmp_path / "missing.toml")]) == 2
    assert main(["--physics-hz", "0"]) == 2
    assert "physics_hz" in capsys.readouterr().err


def test_help_documents_instance_rates_seed_noise_params():
    out = subprocess.run([sys.executable, "-m", "services.sim", "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    for flag in ("--instance", "--imu-hz", "--physics-hz", "--seed", "--noise", "--params",
                 "--boot-arming-delay-s", "--mavlink-bind-port", "--mavlink-target-port", "--mavlink-host"):
        assert flag in out.stdout
    out = subprocess.run([sys.executable, "-m", "services.sim", "--list-params"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "COM_OF_LOSS_T" in out.stdout and "mass_kg" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "services.sim", "--imu-hz", "99999"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "imu_hz" in bad.stderr

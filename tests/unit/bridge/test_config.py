"""The bridge's command line: defaults, shortcuts, and clear errors for bad settings."""

from __future__ import annotations

import pytest

from services.px4_bridge.config import build_parser, config_from_args
from services.runtime import ConfigError

ENV: dict[str, str] = {}


def conf(*argv: str):
    return config_from_args(build_parser().parse_args(list(argv)), env=ENV)


def test_defaults_are_the_px4_sitl_api_link_as_a_gcs():
    c = conf()
    assert str(c.mavlink) == "udpin:127.0.0.1:14540"
    assert c.heartbeat_type == "gcs" and c.source_system == 245 and c.source_component == 190
    assert c.target_system is None and c.target_component == 1 and c.link_timeout_s == 3.0
    rates = {name: hz for _id, name, hz in c.streams}
    assert rates["HIGHRES_IMU"] == 250.0 and rates["LOCAL_POSITION_NED"] == 50.0
    assert rates["ATTITUDE_QUATERNION"] == 50.0 and rates["EXTENDED_SYS_STATE"] == 5.0 and rates["SYS_STATUS"] == 5.0
    assert c.gate.deadline_s == pytest.approx(0.1) and c.gate.quaternion_tolerance == 1e-3
    assert c.confirm_heartbeat and c.request_streams and c.gcs_forward is None
    assert rates["GPS_RAW_INT"] == 10.0 and rates["HIL_STATE_QUATERNION"] == 50.0  # PX4 SIH's ground truth


def test_gps_and_ground_truth_rates():
    c = conf("--gps-rate-hz", "5", "--ground-truth-rate-hz", "0")
    rates = {name: hz for _id, name, hz in c.streams}
    assert rates["GPS_RAW_INT"] == 5.0 and rates["HIL_STATE_QUATERNION"] == 0.0  # 0: not requested
    assert c.ground_truth_hz == 0.0


def test_serial_tcp_and_onboard_flags():
    c = conf("--serial", "/dev/ttyACM0:921600", "--heartbeat-type", "onboard")
    assert c.mavlink.kind == "serial" and c.mavlink.device == "/dev/ttyACM0" and c.mavlink.baud == 921600
    assert c.source_component == 191
    assert conf("--serial", "/dev/ttyUSB0", "--baud", "57600").mavlink.baud == 57600
    c = conf("--tcp", "10.0.0.5:5760", "--target-system", "3", "--gcs-forward", "udpout:127.0.0.1:14550")
    assert (c.mavlink.kind, c.mavlink.host, c.mavlink.port) == ("tcp", "10.0.0.5", 5760)
    assert c.target_system == 3 and str(c.gcs_forward) == "udpout:127.0.0.1:14550"


def test_uorb_is_off_unless_asked_and_shares_with_no_one_unless_asked():
    assert conf().uorb_listen is None and conf("--uorb", "").uorb_listen is None  # compose's empty default
    c = conf("--uorb", "tcp/127.0.0.1:7456")
    assert c.uorb_listen == "tcp/127.0.0.1:7456" and c.uorb_share == ()
    c = conf("--uorb", "tcp/127.0.0.1:7456", "--uorb-share", "tcp/10.0.0.2:7447")
    assert c.uorb_share == ("tcp/10.0.0.2:7447",)


@pytest.mark.parametrize(("argv", "needle"), [
    (["--mavlink", "udpin:1.2.3.4:1", "--serial", "/dev/x"], "only one of"),
    (["--mavlink", "carrier-pigeon:x"], "unknown link type"),
    (["--gcs-forward", "/dev/ttyUSB0"], "UDP or TCP"),
    (["--imu-rate-hz", "nan"], "--imu-rate-hz"),
    (["--gps-rate-hz", "-1"], "--gps-rate-hz"),
    (["--ground-truth-rate-hz", "5000"], "--ground-truth-rate-hz"),
    (["--setpoint-deadline-ms", "0"], "--setpoint-deadline-ms"),
    (["--link-timeout-s", "0.1"], "--link-timeout-s"),
    (["--target-system", "0"], "--target-system"),
    (["--source-system", "300"], "--source-system"),
    (["--command-attempts", "0"], "--command-attempts"),
    (["--uorb", "127.0.0.1:7447"], "--uorb"),
    (["--uorb", "tcp/127.0.0.1:99999"], "--uorb"),
    (["--uorb-share", "tcp/10.0.0.2:7447"], "needs --uorb"),
    (["--uorb", "tcp/127.0.0.1:7456", "--uorb-share", "zenohd"], "--uorb-share"),
])
def test_bad_settings_are_config_errors_naming_the_flag(argv, needle):
    with pytest.raises(ConfigError, match=needle.replace("-", r"\-")):
        conf(*argv)

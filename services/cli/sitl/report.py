"""The report of a flight (``flightstack sitl``): its recording read back, judged by
``analysis.py``, written as ``summary.json`` and ``flight.png``, and PX4's own flight of the same
mission put beside it; the summaries printed at the end of a run."""

from __future__ import annotations

import json
import math
import platform
from importlib import metadata
from pathlib import Path

from schemas import keys
from schemas.messages import GroundTruth, LocalPosition, Px4Attitude
from services import __version__
from services.cli.sitl.analysis import Flight, Goals, analyse
from services.cli.sitl.plot import plot_flight
from services.recorder.mcap_sink import read_mcap


def _versions() -> dict[str, str]:
    out = {"flightstack": __version__, "python": platform.python_version()}
    for dist in ("eclipse-zenoh", "pymavlink", "numpy", "msgspec", "mcap"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def px4_as_reference(local: list[LocalPosition], attitude: list[Px4Attitude]) -> list[GroundTruth]:
    """Without a simulator's ground truth (real PX4 SITL or a vehicle), PX4's own estimate is the
    best reference there is: local position with the nearest attitude. On the ground means within
    3 cm of the boot altitude (PX4's land detector confirms a touchdown only about 1 s later)."""
    out = []
    ai = 0
    ground_z = local[0].z_ned_m if local else 0.0
    for lp in local:
        while ai + 1 < len(attitude) and attitude[ai + 1].t_us <= lp.t_us:
            ai += 1
        att = attitude[ai] if attitude else None
        out.append(GroundTruth(
            t_us=lp.t_us, pub_us=lp.pub_us,
            position_ned_m=(lp.x_ned_m, lp.y_ned_m, lp.z_ned_m),
            velocity_ned_m_s=(lp.vx_ned_m_s, lp.vy_ned_m_s, lp.vz_ned_m_s),
            q_wxyz=att.q_wxyz if att else (1.0, 0.0, 0.0, 0.0),
            roll_rad=att.roll_rad if att else 0.0, pitch_rad=att.pitch_rad if att else 0.0,
            yaw_rad=att.yaw_rad if att else 0.0, angular_velocity_frd_rad_s=(0.0, 0.0, 0.0),
            specific_force_frd_m_s2=(0.0, 0.0, 0.0), motor_thrust_n=(0.0, 0.0, 0.0, 0.0),
            on_ground=lp.z_ned_m >= ground_z - 0.03,
        ))
    return out


REPORT_RATE_HZ = 100.0  # the report judges estimates and setpoints at this resolution (decimated by receive time)


def load_flight(path: Path, vehicle: str) -> tuple[Flight, dict[str, int], str]:
    """The flight from its recording, and what the reference ("truth") is."""
    wanted = (keys.VEHICLE_STATUS, keys.GROUND_TRUTH, keys.PX4_GROUND_TRUTH, keys.LOCAL_POSITION, keys.ATTITUDE,
              keys.ESTIMATOR_STATE, keys.CONTROLLER_STATUS, keys.ATTITUDE_SETPOINT, keys.LOOP_LATENCY)
    counts: dict[str, int] = {}
    # only what the report uses, no covariances, and the loop's streams at most at the report's
    # resolution: a 30 min flight at 1 kHz (3.5 M estimates and setpoints) would not fit in memory
    loop_keys = (keys.ESTIMATOR_STATE.key(vehicle), keys.ATTITUDE_SETPOINT.key(vehicle))
    rec = read_mcap(path, topics={t.key(vehicle) for t in wanted}, counts=counts,
                    drop_fields=frozenset({"covariance"}), max_rate_hz=dict.fromkeys(loop_keys, REPORT_RATE_HZ))
    status = rec.get(keys.VEHICLE_STATUS.key(vehicle), [])
    truth, source = [], ""
    for topic, name in ((keys.GROUND_TRUTH, "sim ground truth"),
                        (keys.PX4_GROUND_TRUTH,
                         "PX4 SIH ground truth (HIL_STATE_QUATERNION, or vehicle_*_groundtruth over uORB)")):
        truth = rec.get(topic.key(vehicle), [])
        if truth:
            source = name
            break
    local = rec.get(keys.LOCAL_POSITION.key(vehicle), [])
    attitude = rec.get(keys.ATTITUDE.key(vehicle), [])
    reference_is_px4 = not truth
    if reference_is_px4:
        truth = px4_as_reference(local, attitude)
        source = "PX4 local position (no simulator ground truth in the recording)"
    flight = Flight(
        truth=truth,
        estimates=rec.get(keys.ESTIMATOR_STATE.key(vehicle), []),
        vehicle=status,
        controller=rec.get(keys.CONTROLLER_STATUS.key(vehicle), []),
        setpoints=rec.get(keys.ATTITUDE_SETPOINT.key(vehicle), []),
        # PX4's own estimate, judged on the truth beside ours (not when it is the reference itself)
        px4_local=[] if reference_is_px4 else local,
        px4_attitude=[] if reference_is_px4 else attitude,
        loop_latency=rec.get(keys.LOOP_LATENCY.key(vehicle), []),
    )
    return flight, dict(sorted(counts.items())), source


def write_report(flight_dir: Path, vehicle: str, controller_code: int | None, goals: Goals,
                 stack_code: int | None = 0, px4_link: str = "mavlink", vehicle_truth: dict | None = None) -> dict:
    """summary.json and flight.png from the flight folder's recording. ``stack_code`` is the
    launcher's verdict (0: every service stopped cleanly and the controller succeeded; None, as
    ``controller_code``: not known);
    ``px4_link`` how the bridge talked to the autopilot ("mavlink" or "uorb")."""
    mcap_path = flight_dir / "recording.mcap"
    flight, counts, truth_source = load_flight(mcap_path, vehicle)
    flight.vehicle_truth = vehicle_truth
    summary = analyse(flight, goals)
    summary["truth_source"] = truth_source
    summary["px4_link"] = px4_link
    summary["controller_exit_code"] = controller_code
    summary["stack_exit_code"] = stack_code
    summary["recording"] = {"path": str(mcap_path), "messages_per_key": counts}
    summary["versions"] = _versions()
    # a code not known (None: a recording judged alone, flightstack report) does not count
    summary["passed"] = bool(summary["passed"] and controller_code in (0, None) and stack_code in (0, None))
    try:
        plot_flight(flight, flight_dir / "flight.png", title=f"SITL flight {flight_dir.name}")
        summary["plot"] = str(flight_dir / "flight.png")
    except ValueError as exc:
        summary["plot"] = f"not drawn: {exc}"
    (flight_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def _latency_line(lat: dict | None) -> str:
    if not lat:
        return "n/a (no traced setpoint)"
    t = lat["total"]
    hops = ", ".join(f"{h} {lat[h]['p50']}" for h in ("bridge_in", "estimator", "controller", "bridge_out"))
    return f"IMU in -> setpoint out p50 {t['p50']} us, p99 {t['p99']} us, max {t['max']} us (p50 per hop: {hops})"


def _identified_line(v: dict) -> str:
    ident, true = v.get("identified") or {}, v.get("true") or {}
    h, th = ident.get("hover_thrust"), true.get("hover_thrust")
    if h is None:
        return "n/a"
    text = f"hover thrust {h:.3f}"
    if th is not None:
        within = v.get("hover_thrust_within_s")
        text += f" (true {th:.3f}; within 0.02 {'never' if within is None else f'{within:.1f} s after take-off'})"
    return text


def _sources(s: dict) -> str:
    src = s.get("horizontal_sources") or {}
    return ", ".join(f"{k} {v}" for k, v in src.items()) or "no hold"


def print_summary(s: dict, out, who: str = "our stack") -> None:
    def fmt(v, unit="", digits=3):
        return "n/a" if v is None else (f"{v:.{digits}f}{unit}" if isinstance(v, float) else f"{v}{unit}")

    rm = s.get("estimator_rmse") or {}
    out.write(
        f"\nflight summary ({who}, over {s.get('px4_link', 'mavlink')})\n"
        f"  reached OFFBOARD      {s['reached_offboard']}  (first setpoint to armed in OFFBOARD: "
        f"{fmt(s['time_to_offboard_s'], ' s', 2)})\n"
        f"  hover RMS error       {fmt(s['hover_rms_m'], ' m')}\n"
        f"  horizontal hold       {fmt(s.get('horizontal_rms_m'), ' m')} RMS about the point, "
        f"{fmt(s.get('horizontal_rms_about_mean_m'), ' m')} about its mean, speed "
        f"{fmt(s.get('horizontal_speed_rms_m_s'), ' m/s')} RMS (from {_sources(s)})\n"
        f"  x/y moves             overshoot {fmt(s.get('xy_step_overshoot_pct'), ' %', 1)}, "
        f"2% settling {fmt(s.get('xy_settling_s'), ' s', 2)}\n"
        f"  step overshoot        {fmt(s['step_overshoot_pct'], ' %', 1)}, "
        f"2% settling {fmt(s['settling_s'], ' s', 2)}\n"
        f"  touchdown speed       {fmt(s['touchdown_speed_m_s'], ' m/s', 2)}\n"
        f"  vehicle identified    {_identified_line(s.get('vehicle') or {})}\n"
        f"  landed and disarmed   {s['landed_disarmed']}\n"
        f"  estimator RMSE        roll {fmt(rm.get('roll_deg'), ' deg', 2)}, "
        f"pitch {fmt(rm.get('pitch_deg'), ' deg', 2)}, "
        f"z {fmt(rm.get('z_m'), ' m')}, vz {fmt(rm.get('vz_m_s'), ' m/s')}\n"
        f"  loop latency          {_latency_line(s.get('loop_latency_us'))}\n"
        f"  checks                {', '.join(f'{k}={v}' for k, v in s['checks'].items())}\n"
        f"  result                {'PASSED' if s['passed'] else 'FAILED'}\n"
    )


def compare_with_px4(flight_dir: Path, ours: dict, theirs: dict | None, vehicle: str) -> dict:
    """Put PX4's own flight beside ours in summary.json (and comparison.png): flight quality on the
    same truth, and each estimator's error. The check ``hold_better_than_px4``: our hold RMS is lower."""
    keep = ("hover_rms_m", "step_overshoot_pct", "settling_s", "touchdown_speed_m_s", "time_to_offboard_s",
            "landed_disarmed", "mission_success", "px4_estimate_rmse", "controller_final_reason",
            "horizontal_rms_m", "horizontal_rms_about_mean_m", "horizontal_speed_rms_m_s", "xy_step_overshoot_pct",
            "xy_settling_s")
    peer = {k: (theirs or {}).get(k) for k in keep}
    peer["flew"] = theirs is not None
    ours["px4_hold"] = peer
    mine, px4 = ours.get("hover_rms_m"), peer.get("hover_rms_m")
    better = mine is not None and px4 is not None and math.isfinite(mine) and math.isfinite(px4) and mine < px4
    ours["checks"]["hold_better_than_px4"] = bool(better)
    ours["passed"] = bool(ours["passed"] and better)
    try:
        ours["comparison_plot"] = str(plot_comparison(flight_dir, flight_dir / "px4_hold", vehicle))
    except (OSError, ValueError) as exc:
        ours["comparison_plot"] = f"not drawn: {exc}"
    (flight_dir / "summary.json").write_text(json.dumps(ours, indent=2, default=str) + "\n")
    return ours


def plot_comparison(ours_dir: Path, px4_dir: Path, vehicle: str) -> Path:
    from services.cli.sitl.plot import plot_side_by_side

    a, _, _ = load_flight(ours_dir / "recording.mcap", vehicle)
    b, _, _ = load_flight(px4_dir / "recording.mcap", vehicle)
    return plot_side_by_side(a, b, ours_dir / "comparison.png")


def print_comparison(s: dict, out) -> None:
    p = s["px4_hold"]

    def f(v, unit, digits=3):
        return "n/a" if v is None else f"{v:.{digits}f}{unit}" if isinstance(v, float) else str(v)

    # each estimator on the same flight (ours): our EKF against PX4's EKF2
    ours_e, px4_e = s.get("estimator_rmse") or {}, s.get("px4_estimate_rmse") or {}
    out.write(
        "\nour stack against PX4's own position hold (same mission, judged on SIH's ground truth)\n"
        f"  hold RMS              ours {f(s.get('hover_rms_m'), ' m')}   PX4 {f(p.get('hover_rms_m'), ' m')}\n"
        f"  horizontal hold RMS   ours {f(s.get('horizontal_rms_m'), ' m')}   PX4 {f(p.get('horizontal_rms_m'), ' m')}"
        f"   (about the mean: ours {f(s.get('horizontal_rms_about_mean_m'), ' m')}, "
        f"PX4 {f(p.get('horizontal_rms_about_mean_m'), ' m')})\n"
        f"  horizontal speed RMS  ours {f(s.get('horizontal_speed_rms_m_s'), ' m/s')}   "
        f"PX4 {f(p.get('horizontal_speed_rms_m_s'), ' m/s')}\n"
        f"  step overshoot        ours {f(s.get('step_overshoot_pct'), ' %', 1)}   "
        f"PX4 {f(p.get('step_overshoot_pct'), ' %', 1)}\n"
        f"  2% settling           ours {f(s.get('settling_s'), ' s', 2)}   PX4 {f(p.get('settling_s'), ' s', 2)}\n"
        f"  touchdown speed       ours {f(s.get('touchdown_speed_m_s'), ' m/s', 2)}   "
        f"PX4 {f(p.get('touchdown_speed_m_s'), ' m/s', 2)}\n"
        f"  estimate z RMSE       ours {f(ours_e.get('z_m'), ' m')}   EKF2 {f(px4_e.get('z_m'), ' m')}\n"
        f"  estimate roll/pitch   ours {f(ours_e.get('roll_deg'), '', 2)}/{f(ours_e.get('pitch_deg'), ' deg', 2)}   "
        f"EKF2 {f(px4_e.get('roll_deg'), '', 2)}/{f(px4_e.get('pitch_deg'), ' deg', 2)}\n"
        f"  result                {'PASSED' if s['passed'] else 'FAILED'} "
        f"(hold better than PX4's: {s['checks'].get('hold_better_than_px4')})\n"
        f"  comparison plot       {s.get('comparison_plot')}\n"
    )

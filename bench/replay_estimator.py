"""Replay a recorded flight through the estimator and judge it on the simulator's ground truth.

    python bench/replay_estimator.py flights/<time>/recording.mcap [--param NAME=VALUE ...]

Feeds the recording's IMU, altimeter, GPS, PX4 attitude (heading), vehicle status and the
controller's setpoints to a fresh filter in the order they were published (what the live
estimator saw), then prints one JSON document: the replayed filter's RMSE against ground truth
(sim or PX4 SIH) while airborne, the live estimator's as recorded, and PX4's own EKF2
(LOCAL_POSITION_NED z, ATTITUDE roll/pitch) on the same truth, as the baseline. Use it to tune
on real-PX4 recordings (``flightstack sitl --px4-sitl ...``) without flying again.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import msgspec
import numpy as np

from schemas import keys
from services.estimator import convert
from services.estimator.config import build_estimator_config, parse_param_assignments
from services.estimator.ekf import make_ekf
from services.px4.clock import Px4Clock
from services.recorder.mcap_sink import read_mcap


def _truth(rec: dict, vehicle: str):
    for topic in keys.TRUTH_TOPICS:
        msgs = rec.get(topic.key(vehicle), [])
        if msgs:
            return topic.key(vehicle), msgs
    raise SystemExit("replay_estimator: the recording holds no ground truth (sim/ground_truth or px4/ground_truth)")


def _rmse(t_est, v_est, t_truth, v_truth, mask_t, mask) -> dict:
    if len(t_est) == 0 or len(v_est) != len(t_est):
        return {"rmse": None}
    ref = np.interp(t_est, t_truth, v_truth)
    air = np.interp(t_est, mask_t, mask.astype(float)) > 0.5
    e = np.asarray(v_est)[air] - ref[air]
    if e.size == 0:
        return {"rmse": None}
    return {"rmse": float(np.sqrt(np.mean(e * e))), "mean": float(e.mean()), "max_abs": float(np.abs(e).max()),
            "n": int(e.size)}


def inject_baro_reset(baro: list, truth: list, after_takeoff_s: float, step_m: float) -> list:
    """The barometer samples as if PX4 had recalibrated it ``after_takeoff_s`` after the take-off
    (truth leaves the ground): the reset counter moves on one sample, which still carries a tenth
    of the step (PX4 averages its samples over a publication interval), the following ones the
    whole step (as PX4 SIH over uORB did in a CI flight)."""
    up = next((g.t_us for g in truth if not g.on_ground and g.position_ned_m[2] < -0.05), None)
    if up is None:
        raise SystemExit("replay_estimator: --baro-reset: the recording never leaves the ground")
    at = up + int(after_takeoff_s * 1e6)
    out, first = [], True
    for m in baro:
        if m.t_us >= at:
            out.append(msgspec.structs.replace(m, z_ned_m=m.z_ned_m + (0.1 if first else 1.0) * step_m,
                                               reset_counter=(m.reset_counter + 1) & 0xFF))
            first = False
        else:
            out.append(m)
    return out


def replay(path: Path, vehicle: str = "1", model: str = "default", altimeter: str = "baro",
           params: dict | None = None, baro_reset: tuple[float, float] | None = None) -> dict:
    rec = read_mcap(path)
    truth_key, truth = _truth(rec, vehicle)
    if baro_reset is not None:
        rec[keys.BARO.key(vehicle)] = inject_baro_reset(rec.get(keys.BARO.key(vehicle), []), truth, *baro_reset)
    conf = build_estimator_config(model=model, altimeter=altimeter, params=params or {})
    ekf = make_ekf(conf.model, conf.params)
    clock = Px4Clock()

    def k(topic):
        return rec.get(topic.key(vehicle), [])

    alt_topic = keys.BARO if altimeter == "baro" else keys.LOCAL_POSITION
    events = [(m.pub_us, 0, m) for m in k(keys.IMU)]
    events += [(m.pub_us, 1, m) for m in k(alt_topic)]
    events += [(m.pub_us, 2, m) for m in k(keys.GPS)]
    events += [(m.pub_us, 3, m) for m in k(keys.ATTITUDE)]
    events += [(m.pub_us, 4, m) for m in k(keys.VEHICLE_STATUS)]
    events += [(m.pub_us, 5, m) for m in k(keys.ATTITUDE_SETPOINT)]
    events.sort(key=lambda e: (e[0], e[1]))
    out = []
    modes = []
    for _, kind, m in events:
        if kind == 0:
            convert.feed_clock(clock, m)
            convert.feed_imu(ekf, m)
            if ekf.initialised:
                x = ekf.state()
                out.append((m.t_us * 1e-6, x[0], x[1], x[3], x[4]))
                modes.append(bool(ekf.health().get("thrust_model", False)) if len(out) % 25 == 0 else None)
        elif kind == 1:
            (convert.feed_baro if altimeter == "baro" else convert.feed_local_position)(ekf, m)
        elif kind == 2:
            convert.feed_gps(ekf, m)
        elif kind == 3:
            convert.feed_attitude(ekf, m)
        elif kind == 4:
            convert.feed_status(ekf, m)
        else:
            convert.feed_setpoint(ekf, m, clock)

    tt = np.array([g.t_us for g in truth]) * 1e-6
    tz = np.array([g.position_ned_m[2] for g in truth])
    tvz = np.array([g.velocity_ned_m_s[2] for g in truth])
    troll = np.array([g.roll_rad for g in truth])
    tpitch = np.array([g.pitch_rad for g in truth])
    airborne = ~np.array([g.on_ground for g in truth]) & (tz < -0.2)

    def judge(t, roll, pitch, z, vz) -> dict:
        return {"roll_deg": _deg(_rmse(t, roll, tt, troll, tt, airborne)),
                "pitch_deg": _deg(_rmse(t, pitch, tt, tpitch, tt, airborne)),
                "z_m": _rmse(t, z, tt, tz, tt, airborne), "vz_m_s": _rmse(t, vz, tt, tvz, tt, airborne)}

    o = np.array(out) if out else np.zeros((0, 5))
    result = {"recording": str(path), "truth": truth_key, "model": model, "altimeter": altimeter,
              "params": params or {},
              "replayed": judge(o[:, 0], o[:, 1], o[:, 2], o[:, 3], o[:, 4]),
              "thrust_model_fraction": float(np.mean([m for m in modes if m is not None])) if modes else 0.0}
    live = k(keys.ESTIMATOR_STATE)
    if live:
        result["live"] = judge(np.array([m.t_us for m in live]) * 1e-6, [m.roll_rad for m in live],
                               [m.pitch_rad for m in live], [m.z_ned_m for m in live], [m.vz_ned_m_s for m in live])
    lp, att = k(keys.LOCAL_POSITION), k(keys.ATTITUDE)
    if lp and att:
        result["px4_ekf2"] = judge(np.array([m.t_us for m in att]) * 1e-6, [m.roll_rad for m in att],
                                   [m.pitch_rad for m in att], [], [])
        lt = np.array([m.t_us for m in lp]) * 1e-6
        result["px4_ekf2"]["z_m"] = _rmse(lt, [m.z_ned_m for m in lp], tt, tz, tt, airborne)
        result["px4_ekf2"]["vz_m_s"] = _rmse(lt, [m.vz_ned_m_s for m in lp], tt, tvz, tt, airborne)
    return result


def _deg(d: dict) -> dict:
    return {k: (math.degrees(v) if isinstance(v, float) and k != "n" else v) for k, v in d.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path, help="recording.mcap of a flight with ground truth")
    ap.add_argument("--vehicle", default="1")
    ap.add_argument("--model", default="default", choices=("default", "seed"))
    ap.add_argument("--altimeter", default="baro", choices=("baro", "local_position"))
    ap.add_argument("--param", action="append", metavar="NAME=VALUE", help="estimator parameter override")
    ap.add_argument("--baro-reset", metavar="T_S:STEP_M",
                    help="replay as if PX4 recalibrated its barometer T_S s after take-off by STEP_M m (its "
                    "reset counter moving one sample before the step shows), e.g. 0.9:-0.7")
    args = ap.parse_args(argv)
    baro_reset = None
    if args.baro_reset:
        try:
            t_s, step_m = (float(v) for v in args.baro_reset.split(":"))
        except ValueError:
            ap.error(f"--baro-reset {args.baro_reset!r} is not T_S:STEP_M (two numbers)")
        baro_reset = (t_s, step_m)
    if not args.recording.is_file():
        print(f"replay_estimator: {args.recording}: no such file", file=sys.stderr)
        return 2
    res = replay(args.recording, args.vehicle, args.model, args.altimeter, parse_param_assignments(args.param),
                 baro_reset)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The sim against real PX4 SITL (SIH): the same mission and the same stack flown on both, judged
on each simulator's ground truth, side by side in JSON (stdout and ``fidelity.json``) and one plot
(``fidelity.png``). Each side flies ``--flights`` times (3; each PX4 a fresh boot, each sim flight
its own seed) and is judged on the means: one flight of real PX4 to the next varies more than the
tolerances (hold RMS 1.3-2.9 cm, overshoot 0.3-1.5 % measured), so one pair proves nothing.

    python bench/report_fidelity.py --px4-sitl PATH [--output DIR] [--seed N] [--flights 3]
    python bench/report_fidelity.py --sim-flight DIR... --px4-flight DIR...   # judge existing flights

PX4 comes from ``--px4-sitl`` or ``FLIGHTSTACK_PX4_SITL`` (see ``flightstack sitl --help``). What is
compared, and how close the sim must be (``tolerances`` in the JSON):

- IMU noise std per body axis in the 5 m hold, as the stack receives it (HIGHRES_IMU): within 25 %;
- PX4's local position (EKF2 on PX4, its emulation in the sim) against truth: mean, RMS and worst
  per axis while armed, shown for both flights; the sim's model, averaged over 30 boots of the same
  flight's timing, must be within 30 % of EKF2's over the 7 real-PX4 flights it was fitted to
  (``services.sim.ekf2_model``; one flight alone varies more than that);
- hover thrust (mean command in the hold): within 0.03;
- hold RMS and step overshoot (means): within a factor 1.5, or within 1.5 cm / 1.5 % of the step,
  whichever is looser: real PX4 alone spans 1.2-2.9 cm and 0.3-1.6 % from one flight to the next
  (9 flights measured), both inside the baro's own 5.8 cm noise, so a ratio of such small numbers
  is mostly noise;
- settling, time to OFFBOARD, touchdown -> PX4's landed, touchdown -> disarm: shown;
- the landing: the same outcome (landed and disarmed by itself, or not).

Exit code 0 when every tolerance holds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

from schemas import keys  # noqa: E402
from services.px4 import sitl as px4_sitl  # noqa: E402
from services.recorder.mcap_sink import read_mcap  # noqa: E402
from services.runtime import lifeline  # noqa: E402
from services.sim.ekf2_model import EKF2_SIH_REFERENCE, local_position_error_stats  # noqa: E402

NOISE_TOL = 0.25
LOCAL_POSITION_TOL = 0.30
HOVER_THRUST_TOL = 0.03
QUALITY_FACTOR = 1.5
# PX4 itself, 9 flights of this mission on this machine: hold RMS 1.2-2.9 cm, overshoot 0.3-1.6 %.
# Below these floors the sim is inside PX4's own flight-to-flight spread, whatever the ratio.
HOLD_FLOOR_M = 0.015
OVERSHOOT_FLOOR_PCT = 1.5


def fly(out: Path, seed: int, px4: str | None, port_base: int) -> Path:
    """One ``flightstack sitl`` flight into ``out``; the folder (its summary.json may say FAILED)."""
    cmd = [sys.executable, "-m", "services.cli", "sitl", "--output", str(out), "--seed", str(seed),
           "--port-base", str(port_base), "--timeout", "200"]
    if px4:
        cmd += ["--px4-sitl", px4, "--no-px4-hold"]
    print(f"flying {'real PX4 SITL' if px4 else 'the sim'} -> {out}", file=sys.stderr, flush=True)
    with open(out.parent / f"{out.name}.log", "w") as log:
        subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, timeout=420, check=False,
                       env=lifeline.child_env(dict(os.environ)))  # a killed bench leaves no flight behind
    if not (out / "summary.json").exists():
        raise SystemExit(f"report_fidelity: the flight into {out} wrote no summary.json; "
                         f"see {out.parent / out.name}.log")
    return out


def _truth(rec: dict, vehicle: str) -> list:
    return rec.get(keys.GROUND_TRUTH.key(vehicle)) or rec.get(keys.PX4_GROUND_TRUTH.key(vehicle)) or []


def measure(folder: Path, vehicle: str = "1") -> dict:
    """The numbers the report compares, from one flight folder."""
    summary = json.loads((folder / "summary.json").read_text())
    rec = read_mcap(folder / "recording.mcap")
    truth = _truth(rec, vehicle)
    ctrl = rec.get(keys.CONTROLLER_STATUS.key(vehicle), [])
    status = rec.get(keys.VEHICLE_STATUS.key(vehicle), [])
    imu = rec.get(keys.IMU.key(vehicle), [])
    lp = rec.get(keys.LOCAL_POSITION.key(vehicle), [])
    if not truth or not imu or not ctrl:
        raise ValueError(f"{folder}: the recording lacks ground truth, IMU or controller status")
    # the judged hold: the last 20 s at the 5 m setpoint (host clock)
    hold = [c.pub_us for c in ctrl if c.phase == "MISSION" and abs(c.altitude_setpoint_m - 5.0) < 1e-3]
    t_end = max(hold)
    t_start = t_end - 20e6
    ipub = np.array([m.pub_us for m in imu])
    w = (ipub > t_start) & (ipub < t_end)
    acc = np.array([m.accel_m_s2 for m in imu])[w]
    gyr = np.array([m.gyro_rad_s for m in imu])[w]
    # white-noise std from successive differences (insensitive to the slow motion of the hold)
    accel_std = (np.std(np.diff(acc, axis=0), axis=0) / math.sqrt(2)).tolist()
    gyro_std = (np.std(np.diff(gyr, axis=0), axis=0) / math.sqrt(2)).tolist()
    thrust = [c.thrust for c in ctrl if t_start < c.pub_us < t_end and math.isfinite(c.thrust)]
    # PX4's local position against truth while armed
    tpub = np.array([g.pub_us for g in truth])
    armed = [s.pub_us for s in status if s.armed]
    lpub = np.array([m.pub_us for m in lp])
    lp_err: dict = {"abs_mean_m": [], "mean_m": [], "rms_m": [], "worst_m": []}
    series = {}
    if armed and lp:
        m = (lpub >= armed[0]) & (lpub <= armed[-1])
        for i, name in enumerate(("x_ned_m", "y_ned_m", "z_ned_m")):
            e = np.array([getattr(p, name) for p in lp]) - np.interp(lpub, tpub, [g.position_ned_m[i] for g in truth])
            e = e[m]
            lp_err["mean_m"].append(float(e.mean()))
            lp_err["abs_mean_m"].append(float(abs(e.mean())))
            lp_err["rms_m"].append(float(np.sqrt(np.mean(e * e))))
            lp_err["worst_m"].append(float(np.abs(e).max()))
            series[name] = ((lpub[m] - armed[0]) * 1e-6, e)
    # touchdown (truth) -> PX4's landed -> disarmed
    ground = [g.on_ground for g in truth]
    touchdown = None
    for k in range(len(truth) - 1, 0, -1):
        if ground[k] and not ground[k - 1]:
            touchdown = truth[k].pub_us
            break
    landed_s = disarm_s = None
    if touchdown is not None:
        landed = [s.pub_us for s in status if s.pub_us >= touchdown and s.landed_state_name == "ON_GROUND"]
        disarmed = [s.pub_us for s in status if s.pub_us >= touchdown and not s.armed]
        landed_s = (landed[0] - touchdown) * 1e-6 if landed else None
        disarm_s = (disarmed[0] - touchdown) * 1e-6 if disarmed else None
    t0 = armed[0] if armed else tpub[0]
    air = [g.pub_us for g in truth if not g.on_ground]
    return {
        "armed_s": (armed[-1] - armed[0]) * 1e-6 if armed else 0.0,
        "airborne_s": ((air[0] - t0) * 1e-6, (air[-1] - t0) * 1e-6) if air else (0.0, 0.0),
        "folder": str(folder),
        "truth_source": summary.get("truth_source"),
        "imu_accel_std_m_s2": accel_std,
        "imu_gyro_std_rad_s": gyro_std,
        "local_position_error": lp_err,
        "hover_thrust": float(np.mean(thrust)) if thrust else None,
        "hover_rms_m": summary.get("hover_rms_m"),
        "step_overshoot_pct": summary.get("step_overshoot_pct"),
        "settling_s": summary.get("settling_s"),
        "time_to_offboard_s": summary.get("time_to_offboard_s"),
        "touchdown_to_landed_s": landed_s,
        "touchdown_to_disarm_s": disarm_s,
        "landed_disarmed": summary.get("landed_disarmed"),
        "passed_goals": summary.get("passed"),
        "_plot": {
            "alt": ((tpub - t0) * 1e-6, np.array([-g.position_ned_m[2] for g in truth])),
            "thrust": ((np.array([c.pub_us for c in ctrl]) - t0) * 1e-6, np.array([c.thrust for c in ctrl])),
            "lp": series,
        },
    }


SCALARS = ("hover_thrust", "hover_rms_m", "step_overshoot_pct", "settling_s", "time_to_offboard_s",
           "touchdown_to_landed_s", "touchdown_to_disarm_s")


def combine(flights: list[dict]) -> dict:
    """Several flights of one side as one: the mean of every number (the flights vary more than
    the tolerances from one to the next, on real PX4 as in the sim), landed only if all landed."""

    def mean(vals):
        vals = [v for v in vals if v is not None and math.isfinite(v)]
        return float(np.mean(vals)) if vals else None

    out = {k: flights[0][k] for k in ("truth_source", "_plot")}
    out["flights"] = [f["folder"] for f in flights]
    for k in SCALARS:
        out[k] = mean([f[k] for f in flights])
    for k in ("imu_accel_std_m_s2", "imu_gyro_std_rad_s"):
        out[k] = np.mean([f[k] for f in flights], axis=0).tolist()
    out["local_position_error"] = {
        stat: np.mean([f["local_position_error"][stat] for f in flights], axis=0).tolist()
        for stat in flights[0]["local_position_error"]}
    out["armed_s"] = mean([f["armed_s"] for f in flights])
    out["airborne_s"] = tuple(np.mean([f["airborne_s"] for f in flights], axis=0).tolist())
    out["landed_disarmed"] = all(f["landed_disarmed"] for f in flights)
    out["passed_goals"] = all(f["passed_goals"] for f in flights)
    out["per_flight"] = [{k: f[k] for k in (*SCALARS, "landed_disarmed", "folder")} for f in flights]
    return out


def _within_factor(a, b, factor: float, floor: float) -> bool:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return False
    return abs(a - b) <= floor or (min(a, b) > 0 and max(a, b) / min(a, b) <= factor)


def compare(sim: dict, px4: dict, model: dict) -> dict:
    checks: dict[str, bool] = {}
    for key in ("imu_accel_std_m_s2", "imu_gyro_std_rad_s"):
        for axis, a, b in zip("xyz", sim[key], px4[key], strict=True):
            checks[f"{key}_{axis}"] = abs(a - b) <= NOISE_TOL * b
    ref = EKF2_SIH_REFERENCE
    for stat in ("abs_mean_m", "rms_m", "worst_m"):
        for axis, a, b in zip("xyz", model[stat], ref[stat], strict=True):
            checks[f"local_position_{stat}_{axis}"] = abs(a - b) <= LOCAL_POSITION_TOL * b
    checks["hover_thrust"] = (sim["hover_thrust"] is not None and px4["hover_thrust"] is not None
                              and abs(sim["hover_thrust"] - px4["hover_thrust"]) <= HOVER_THRUST_TOL)
    checks["hold_rms"] = _within_factor(sim["hover_rms_m"], px4["hover_rms_m"], QUALITY_FACTOR, HOLD_FLOOR_M)
    checks["step_overshoot"] = _within_factor(sim["step_overshoot_pct"], px4["step_overshoot_pct"], QUALITY_FACTOR,
                                              OVERSHOOT_FLOOR_PCT)
    checks["landing_outcome"] = bool(sim["landed_disarmed"]) == bool(px4["landed_disarmed"])
    return checks


def plot(sim: dict, px4: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 8))
    for m, label, color in ((px4, "real PX4 (SIH)", "tab:blue"), (sim, "sim", "tab:orange")):
        t, alt = m["_plot"]["alt"]
        ax[0, 0].plot(t, alt, color=color, label=label)
        t, thr = m["_plot"]["thrust"]
        ax[1, 0].plot(t, thr, color=color, label=label, lw=0.8)
        for name, ls in (("x_ned_m", ":"), ("y_ned_m", "--"), ("z_ned_m", "-")):
            if name in m["_plot"]["lp"]:
                t, e = m["_plot"]["lp"][name]
                ax[0, 1].plot(t, e, ls, color=color, lw=0.8, label=f"{label} {name[0]}")
    x = np.arange(6)
    width = 0.38
    names = ["acc x", "acc y", "acc z", "gyro x x10", "gyro y x10", "gyro z x10"]
    for off, m, label, color in ((-width / 2, px4, "real PX4", "tab:blue"), (width / 2, sim, "sim", "tab:orange")):
        vals = list(m["imu_accel_std_m_s2"]) + [10 * v for v in m["imu_gyro_std_rad_s"]]
        ax[1, 1].bar(x + off, vals, width, color=color, label=label)
    ax[1, 1].set_xticks(x, names)
    ax[0, 0].set_ylabel("altitude (truth), m")
    ax[0, 1].set_ylabel("PX4 local position - truth, m")
    ax[1, 0].set_ylabel("thrust command")
    ax[1, 1].set_ylabel("IMU noise std in the hold (m/s^2, rad/s x10)")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    ax[1, 0].set_xlabel("time since arming, s")
    ax[0, 0].set_xlabel("time since arming, s")
    fig.suptitle("the sim against real PX4 SITL: same mission, same stack, each on its own ground truth")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4-sitl", default=None, help=f"PX4 SITL to start (default ${px4_sitl.ENV_VAR})")
    ap.add_argument("--output", type=Path, default=None, help="report folder (default flights/fidelity-<pid>)")
    ap.add_argument("--seed", type=int, default=1, help="first sim seed (default 1; flight k flies seed + k)")
    ap.add_argument("--flights", type=int, default=3, help="flights per side, compared on their means (default 3)")
    ap.add_argument("--port-base", type=int, default=7650, help="Zenoh loopback port base for the flights")
    ap.add_argument("--sim-flight", type=Path, nargs="+", help="judge these existing sim flight folders instead")
    ap.add_argument("--px4-flight", type=Path, nargs="+", help="judge these existing real-PX4 flight folders instead")
    args = ap.parse_args(argv)
    if args.flights < 1:
        ap.error("--flights must be >= 1")
    out = (args.output or ROOT / "flights" / f"fidelity-{os.getpid()}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    px4_flights = args.px4_flight
    if px4_flights is None:
        install = px4_sitl.find_install(args.px4_sitl)
        if install is None:
            print(f"report_fidelity: no PX4 SITL: pass --px4-sitl PATH or set {px4_sitl.ENV_VAR} "
                  "(or --px4-flight DIR of a real-PX4 flight)", file=sys.stderr)
            return 2
        # one flight after the other (each PX4 a fresh boot), so one port base serves them all
        px4_flights = [fly(out / f"px4-{k + 1}", args.seed + k, str(install.path), args.port_base)
                       for k in range(args.flights)]
    sim_flights = args.sim_flight or [fly(out / f"sim-{k + 1}", args.seed + k, None, args.port_base)
                                      for k in range(args.flights)]
    sim = combine([measure(f) for f in sim_flights])
    px4 = combine([measure(f) for f in px4_flights])
    model = local_position_error_stats(sim["armed_s"], sim["airborne_s"])
    checks = compare(sim, px4, model)
    plot(sim, px4, out / "fidelity.png")
    report = {
        "sim": {k: v for k, v in sim.items() if not k.startswith("_")},
        "px4": {k: v for k, v in px4.items() if not k.startswith("_")},
        "ekf2_reference": EKF2_SIH_REFERENCE,
        "sim_ekf2_model_over_seeds": model,
        "tolerances": {"imu_noise_std_rel": NOISE_TOL, "local_position_rel_to_reference": LOCAL_POSITION_TOL,
                       "hover_thrust_abs": HOVER_THRUST_TOL, "hold_rms_and_overshoot_factor": QUALITY_FACTOR,
                       "hold_rms_floor_m": HOLD_FLOOR_M, "overshoot_floor_pct": OVERSHOOT_FLOOR_PCT},
        "checks": checks,
        "plot": str(out / "fidelity.png"),
        "pass": all(checks.values()),
    }
    text = json.dumps(report, indent=2, default=float)
    (out / "fidelity.json").write_text(text + "\n")
    print(text)
    return 0 if report["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""The flight envelope (a report, not a timed test): JSON + PNG.

    python bench/report_envelope.py [--vehicles 24] [--seed 1] [--px4] [--quick] [--out out/envelope]

Any PX4 multirotor, held in three axes with no vehicle parameter given: a seeded grid of vehicles
across the envelope (mass 0.6-2.0 kg, maximum thrust per rotor 3-10 N with thrust-to-weight
1.4-5, linear drag SIH_KDV 0.1-1.0 N/(m/s), inertia 0.5-2x SIH's default, in any combination; its
corners first) flies the quality mission with a horizontal move (take off to 5 m, hold 22 s, step
2 m -> 5 m, move 3 m north and 2 m east, back, land) in the socket-free sim
(``services.sim.batch.BatchSim`` with the controller's sequencer and the estimator's EKF core in
the loop, ``harness.simflight``), judged on the sim's truth by the analysis of every
``flightstack sitl`` flight (``services.cli.sitl.analysis``). Then the default vehicle in wind
(5 m/s steady plus 1 m/s RMS gusts, seeded). With ``--px4`` the envelope's corners also fly on
real PX4 SITL (SIH, ``$FLIGHTSTACK_PX4_SITL``) through ``flightstack sitl --airframe``, judged on
SIH's truth, with PX4's own position hold of the same mission beside ours.

Prints the JSON document (each vehicle: its truth, what was identified, every goal's number);
writes report.json and report.png (each goal against thrust-to-weight and against drag).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.simflight import BatchFlight, wait_boot  # noqa: E402
from services.cli.sitl import analysis  # noqa: E402
from services.cli.sitl.analysis import Goals  # noqa: E402
from services.controller.mission import mission_from_dict  # noqa: E402
from services.runtime import lifeline  # noqa: E402
from services.sim.params import G, SimParams  # noqa: E402

DEFAULT = SimParams()
# the envelope of the issue; thrust-to-weight = 4 T_max / (m g)
MASS_KG = (0.6, 2.0)
T_MAX_N = (3.0, 10.0)
TW = (1.4, 5.0)
KDV = (0.1, 1.0)
INERTIA_SCALE = (0.5, 2.0)

# the goals across the envelope, on truth
GOALS = {"hover_rms_m": 0.05, "horizontal_rms_m": 0.15, "step_overshoot_pct": 5.0, "settling_s": 5.0,
         "touchdown_speed_m_s": 0.5, "hover_thrust_error": 0.02, "hover_thrust_within_s": 5.0}
WIND_GOALS = {"horizontal_rms_m": 0.15, "hover_rms_m": 0.05, "roll_deg": 0.6, "pitch_deg": 0.6}


def mission(quick: bool):
    hold = 10.0 if quick else 22.0
    return mission_from_dict({"name": "envelope", "position_hold": True, "steps": [
        {"takeoff": 5.0}, {"hold": hold}, {"altitude": 2.0}, {"hold": 6.0}, {"altitude": 5.0}, {"hold": 6.0},
        {"goto": {"north_m": 3.0, "east_m": 2.0}}, {"hold": 6.0}, {"goto": {"north_m": 0.0, "east_m": 0.0}},
        {"hold": 4.0}, {"land": True}]})


def vehicle(mass_kg: float, tw: float, kdv: float, inertia: float, name: str = "") -> dict:
    t_max = tw * mass_kg * G / 4.0
    return {"name": name or f"m{mass_kg:.2f}_tw{tw:.2f}_kdv{kdv:.2f}_j{inertia:.2f}", "mass_kg": mass_kg,
            "max_thrust_n": t_max, "drag_n_per_m_s": kdv, "inertia_scale": inertia, "thrust_to_weight": tw,
            "hover_thrust": mass_kg * G / (4.0 * t_max)}


def corners() -> list[dict]:
    """The envelope's corners: each bound of mass at each feasible bound of thrust-to-weight (the
    thrust per rotor within 3-10 N), drag and inertia at their ends."""
    out = []
    for m in MASS_KG:
        lo = max(TW[0], 4 * T_MAX_N[0] / (m * G))
        hi = min(TW[1], 4 * T_MAX_N[1] / (m * G))
        out.append(vehicle(m, lo, KDV[1], INERTIA_SCALE[1], f"corner m{m:g} weak, high drag, 2x inertia"))
        out.append(vehicle(m, hi, KDV[0], INERTIA_SCALE[0], f"corner m{m:g} powerful, low drag, 0.5x inertia"))
    out.append(vehicle(DEFAULT.mass_kg, 4 * DEFAULT.max_thrust_n / (DEFAULT.mass_kg * G), DEFAULT.drag_n_per_m_s,
                       1.0, "SIH default"))
    return out


def grid(n: int, seed: int) -> list[dict]:
    """The corners, then seeded uniform draws within the envelope (rejected where the thrust per
    rotor falls outside 3-10 N)."""
    rng = random.Random(seed)
    out = corners()
    while len(out) < n:
        m = rng.uniform(*MASS_KG)
        tw = rng.uniform(*TW)
        if not T_MAX_N[0] <= tw * m * G / 4 <= T_MAX_N[1]:
            continue
        out.append(vehicle(m, tw, rng.uniform(*KDV), math.exp(rng.uniform(*map(math.log, INERTIA_SCALE)))))
    return out


def sim_params(v: dict) -> SimParams:
    j = v["inertia_scale"]
    return DEFAULT.replace(mass_kg=v["mass_kg"], max_thrust_n=v["max_thrust_n"], drag_n_per_m_s=v["drag_n_per_m_s"],
                           ixx_kg_m2=DEFAULT.ixx_kg_m2 * j, iyy_kg_m2=DEFAULT.iyy_kg_m2 * j,
                           izz_kg_m2=DEFAULT.izz_kg_m2 * j)


def judged(summary: dict) -> dict:
    v = summary.get("vehicle") or {}
    return {
        "hover_rms_m": summary.get("hover_rms_m"), "horizontal_rms_m": summary.get("horizontal_rms_m"),
        "horizontal_rms_about_mean_m": summary.get("horizontal_rms_about_mean_m"),
        "horizontal_speed_rms_m_s": summary.get("horizontal_speed_rms_m_s"),
        "step_overshoot_pct": summary.get("step_overshoot_pct"), "settling_s": summary.get("settling_s"),
        "xy_step_overshoot_pct": summary.get("xy_step_overshoot_pct"), "xy_settling_s": summary.get("xy_settling_s"),
        "touchdown_speed_m_s": summary.get("touchdown_speed_m_s"), "landed_disarmed": summary.get("landed_disarmed"),
        "mission_success": summary.get("mission_success"), "reason": summary.get("controller_final_reason"),
        "hover_thrust_identified": (v.get("identified") or {}).get("hover_thrust"),
        "hover_thrust_error": v.get("hover_thrust_error"), "hover_thrust_within_s": v.get("hover_thrust_within_s"),
        "identified": v.get("identified"), "estimator_rmse": summary.get("estimator_rmse"),
    }


def meets(row: dict, goals: dict) -> dict[str, bool]:
    out = {}
    for k, lim in goals.items():
        val = row.get(k)
        if k == "hover_thrust_error" and val is not None:
            val = abs(val)
        out[k] = val is not None and math.isfinite(val) and val <= lim
    out["landed_disarmed"] = bool(row.get("landed_disarmed"))
    return out


def fly_sim(v: dict, seed: int, quick: bool, wind: dict | None = None) -> dict:
    p = sim_params(v)
    f = BatchFlight(mission(quick), seed=seed, sim_kwargs={"params": p, "wind": wind})
    wait_boot(f, 6.0)
    f.fly(timeout_s=300.0)
    f.record.vehicle_truth = {"hover_thrust": p.hover_thrust(), "thrust_to_weight": 4 * p.max_thrust_n /
                              (p.mass_kg * G), "mass_kg": p.mass_kg, "max_thrust_n": p.max_thrust_n,
                              "drag_n_per_m_s": p.drag_n_per_m_s}
    s = analysis.analyse(f.record, Goals(hover_window_s=8.0 if quick else 20.0))
    row = judged(s)
    row["checks"] = meets(row, GOALS)
    return row


def fly_px4(v: dict, px4: str, out: Path, timeout_s: float) -> dict:
    """One corner on real PX4 (SIH) through flightstack sitl, PX4's own hold beside ours."""
    j = v["inertia_scale"]
    airframe = {"mass_kg": v["mass_kg"], "max_thrust_n": v["max_thrust_n"], "drag_n_per_m_s": v["drag_n_per_m_s"],
                "ixx_kg_m2": DEFAULT.ixx_kg_m2 * j, "iyy_kg_m2": DEFAULT.iyy_kg_m2 * j,
                "izz_kg_m2": DEFAULT.izz_kg_m2 * j}
    cmd = [sys.executable, "-m", "services.cli", "sitl", "--px4-sitl", px4, "--output", str(out), "--timeout",
           str(timeout_s), "--mission", "quality"]
    for k, val in airframe.items():
        cmd += ["--airframe", f"{k}={val:.6g}"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3 * timeout_s + 120,
                       env=lifeline.child_env(dict(os.environ)))  # a killed bench leaves no flight behind
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {"error": f"no summary (exit {r.returncode}): {r.stdout[-800:]} {r.stderr[-800:]}"}
    row = judged(s)
    row["checks"] = meets(row, GOALS)
    peer = s.get("px4_hold") or {}
    row["px4_hold"] = {k: peer.get(k) for k in ("hover_rms_m", "horizontal_rms_m", "horizontal_rms_about_mean_m",
                                                 "horizontal_speed_rms_m_s", "step_overshoot_pct", "settling_s",
                                                 "touchdown_speed_m_s")}
    row["exit_code"] = r.returncode
    row["flight_dir"] = str(out)
    return row


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ("hover_rms_m", "horizontal_rms_m", "step_overshoot_pct", "settling_s", "touchdown_speed_m_s",
            "hover_thrust_error")
    fig, axes = plt.subplots(len(keys), 2, figsize=(11, 2.3 * len(keys)), constrained_layout=True)
    for i, k in enumerate(keys):
        for jx, (x_key, label) in enumerate((("thrust_to_weight", "thrust-to-weight"),
                                              ("drag_n_per_m_s", "drag SIH_KDV (N/(m/s))"))):
            ax = axes[i][jx]
            xs = [r["vehicle"][x_key] for r in rows if r["sim"].get(k) is not None]
            ys = [abs(r["sim"][k]) if k == "hover_thrust_error" else r["sim"][k]
                  for r in rows if r["sim"].get(k) is not None]
            ax.scatter(xs, ys, s=14, c=["tab:green" if r["sim"]["checks"].get(k, True) else "tab:red"
                                        for r in rows if r["sim"].get(k) is not None])
            lim = GOALS.get(k)
            if lim is not None:
                ax.axhline(lim, color="r", lw=0.7, ls="--")
            ax.set_ylabel(k.replace("_", " "), fontsize=8)
            if i == len(keys) - 1:
                ax.set_xlabel(label)
            ax.grid(alpha=0.3)
    fig.suptitle("the envelope in the sim (green: goal met, dashed: the goal)")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "out" / "envelope"))
    p.add_argument("--vehicles", type=int, default=24, help="vehicles in the sim grid (>= the 5 corners; 24)")
    p.add_argument("--seed", type=int, default=1, help="grid and flight seed (1)")
    p.add_argument("--quick", action="store_true", help="10 s hover windows")
    p.add_argument("--px4", action="store_true", help=f"also fly the corners on real PX4 (${'FLIGHTSTACK_PX4_SITL'})")
    args = p.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    rows = []
    for i, v in enumerate(grid(args.vehicles, args.seed)):
        t0 = time.perf_counter()
        row = {"vehicle": v, "sim": fly_sim(v, args.seed + i, args.quick)}
        row["wall_s"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        s = row["sim"]
        print(f"[{i + 1}/{args.vehicles}] {v['name']}: z {s['hover_rms_m']}, xy {s['horizontal_rms_m']}, "
              f"hover {s['hover_thrust_identified']} (true {v['hover_thrust']:.3f})", file=sys.stderr)
    wind = {"mean_ned_m_s": (0.0, 5.0, 0.0), "gust_std_m_s": 1.0, "gust_tau_s": 2.0}
    windy = fly_sim(corners()[-1], args.seed, args.quick, wind=wind)
    windy_rm = windy.get("estimator_rmse") or {}
    windy["checks"] = {k: (windy.get(k) if k in windy else windy_rm.get(k)) is not None
                       and (windy.get(k) if k in windy else windy_rm.get(k)) <= lim for k, lim in WIND_GOALS.items()}
    px4_rows = []
    if args.px4:
        px4 = os.environ.get("FLIGHTSTACK_PX4_SITL")
        if not px4:
            print("report_envelope: --px4 needs FLIGHTSTACK_PX4_SITL (a PX4 SITL build or launcher)", file=sys.stderr)
            return 2
        tmp = Path(tempfile.mkdtemp(prefix="envelope-px4-", dir=out_dir))
        for v in corners():
            px4_rows.append({"vehicle": v, "px4": fly_px4(v, px4, tmp / v["name"].replace(" ", "_"), 200.0)})
    doc = {
        "report": "flight envelope (sim grid + real PX4 corners), judged on ground truth",
        "envelope": {"mass_kg": MASS_KG, "max_thrust_n": T_MAX_N, "thrust_to_weight": TW, "drag_n_per_m_s": KDV,
                     "inertia_scale": INERTIA_SCALE},
        "goals": GOALS, "wind_goals": WIND_GOALS, "seed": args.seed,
        "sim": rows,
        "sim_all_goals_met": {k: all(r["sim"]["checks"][k] for r in rows) for k in rows[0]["sim"]["checks"]},
        "wind": {"wind": wind, "vehicle": "SIH default", **windy},
        "px4_corners": px4_rows,
        "wall_s": round(time.perf_counter() - wall0, 1),
    }
    (out_dir / "report.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    plot(rows, out_dir / "report.png")
    print(json.dumps(doc, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

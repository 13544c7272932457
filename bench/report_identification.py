"""The vehicle identified in flight, and the vertical loop on it, across the envelope (a report,
not a timed test): JSON on stdout.

    python bench/report_identification.py [--seed 1] [--jobs 2] [--vehicles NAME,...] [--list]

Flies ``services/controller/missions/quality.toml`` (take off to 5 m, hold 22 s, step to 2 m,
hold, step 2 m -> 5 m, hold, land) in the socket-free sim (``harness.simflight.BatchFlight``, the
project's EKF core estimating) on every vehicle of :data:`VEHICLES`, no vehicle parameter given
to the stack, and judges each flight on ground truth by ``services.cli.sitl.analysis`` (as every
``flightstack sitl`` flight): the vertical hold (RMS over the last 20 s of the longest hold), the
worst step's overshoot and 2 % settling, the touchdown speed; plus what only the batch flight
knows: the identified hover thrust (``VerticalFilter.identity()``) against the sim's true one
(``SimParams.hover_thrust()``), the time from take-off until it stays within 0.02 of it, the
identified vertical drag against the sim's (``drag_n_per_m_s / mass_kg``), the height estimate's
error.

The controller gets the identified hover thrust as the estimator publishes it
(``EstimatorState.vehicle``): ``AltitudeController.update(..., hover_thrust_hint=...)`` with the
hover thrust once ``converged`` (as ``pilot.py`` passes it; until it does, this report passes it
itself, see :func:`hint_from_estimator`).

The envelope: mass 0.6-2.0 kg, max thrust per rotor 3-10 N with thrust-to-weight 1.4-5, drag
(SIH_KDV) 0.1-1.0 N/(m/s), inertia 0.5-2x SIH's; the corners: light and powerful (T/W 5), heavy
and weak (T/W 1.4), high drag per mass with double inertia, and the least drag per mass.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from harness.simflight import BatchFlight, wait_boot  # noqa: E402
from services.cli.sitl import analysis  # noqa: E402
from services.controller.mission import load_mission  # noqa: E402
from services.sim.params import G, SimParams  # noqa: E402

MISSION = ROOT / "services" / "controller" / "missions" / "quality.toml"
SEED = 1
WITHIN = 0.02  # hover thrust identified within this of the truth
BASE = SimParams()


def _thrust_for(mass_kg: float, t_w: float) -> float:
    """Max thrust per rotor (N) giving a quadrotor of this mass that thrust-to-weight ratio."""
    return t_w * mass_kg * G / 4.0


def _inertia(scale: float) -> dict[str, float]:
    return {"ixx_kg_m2": BASE.ixx_kg_m2 * scale, "iyy_kg_m2": BASE.iyy_kg_m2 * scale,
            "izz_kg_m2": BASE.izz_kg_m2 * scale}


# name -> SimParams fields (the rest SIH's defaults): every vehicle explicit
VEHICLES: dict[str, dict[str, float]] = {
    "sih_default": {},
    # the corners
    "light_powerful_tw5": {"mass_kg": 0.6, "max_thrust_n": _thrust_for(0.6, 5.0), "drag_n_per_m_s": 0.1,
                           **_inertia(0.5)},
    "heavy_weak_tw1.4": {"mass_kg": 2.0, "max_thrust_n": _thrust_for(2.0, 1.4)},
    "heavy_weak_tw1.4_low_drag_2x_inertia": {"mass_kg": 2.0, "max_thrust_n": _thrust_for(2.0, 1.4),
                                             "drag_n_per_m_s": 0.1, **_inertia(2.0)},
    "light_high_drag_2x_inertia": {"mass_kg": 0.6, "max_thrust_n": 3.0, "drag_n_per_m_s": 1.0, **_inertia(2.0)},
    "light_powerful_high_drag_2x_inertia": {"mass_kg": 0.6, "max_thrust_n": _thrust_for(0.6, 5.0),
                                            "drag_n_per_m_s": 1.0, **_inertia(2.0)},
    # the mass / thrust grid (drag and inertia SIH's)
    "m0.6_t3": {"mass_kg": 0.6, "max_thrust_n": 3.0},
    "m0.6_t5": {"mass_kg": 0.6, "max_thrust_n": 5.0},
    "m1.0_t7.5": {"mass_kg": 1.0, "max_thrust_n": 7.5},
    "m1.0_t10": {"mass_kg": 1.0, "max_thrust_n": 10.0},
    "m1.0_t8_sih_t_max8": {"mass_kg": 1.0, "max_thrust_n": 8.0},
    "m1.4_t5_sih_mass1.4": {"mass_kg": 1.4, "max_thrust_n": 5.0},
    "m1.4_t7.5": {"mass_kg": 1.4, "max_thrust_n": 7.5},
    "m1.4_t10": {"mass_kg": 1.4, "max_thrust_n": 10.0},
    "m2.0_t7.5": {"mass_kg": 2.0, "max_thrust_n": 7.5},
    "m2.0_t10": {"mass_kg": 2.0, "max_thrust_n": 10.0},
    # drag and inertia
    "m1.0_t5_low_drag": {"drag_n_per_m_s": 0.1},
    "m1.0_t5_drag0.5": {"drag_n_per_m_s": 0.5},
    "m1.4_t5_low_drag": {"mass_kg": 1.4, "max_thrust_n": 5.0, "drag_n_per_m_s": 0.1},
    "m2.0_t10_low_drag": {"mass_kg": 2.0, "max_thrust_n": 10.0, "drag_n_per_m_s": 0.1},
    "m0.6_t5_low_drag_half_inertia": {"mass_kg": 0.6, "max_thrust_n": 5.0, "drag_n_per_m_s": 0.1, **_inertia(0.5)},
    "m1.0_t5_2x_inertia": {**_inertia(2.0)},
    "m1.0_t5_half_inertia": {**_inertia(0.5)},
    "m1.4_t7.5_drag0.5_2x_inertia": {"mass_kg": 1.4, "max_thrust_n": 7.5, "drag_n_per_m_s": 0.5, **_inertia(2.0)},
}


def hint_from_estimator(flight: BatchFlight) -> None:
    """Give the controller the estimator's identified hover thrust, as pilot.py does with
    ``EstimatorState.vehicle`` (the hover thrust once converged, else none), unless the caller
    already passes one."""
    alt = flight.seq.alt
    law = alt.update

    def update(*args, **kw):
        if "hover_thrust_hint" not in kw:
            ident = flight.ekf.vert.identity()
            kw["hover_thrust_hint"] = ident.hover_thrust if ident.converged else None
        return law(*args, **kw)

    alt.update = update


def fly(name: str, seed: int = SEED, hint: bool = True, estimator: dict | None = None) -> dict:
    """One vehicle: the quality mission, judged on truth."""
    params = BASE.replace(**VEHICLES[name])
    mission = load_mission(MISSION)
    f = BatchFlight(mission, seed=seed, sim_kwargs={"params": params})
    if estimator:
        from services.estimator.vertical import VerticalFilter

        f.ekf.vparams = dataclasses.replace(f.ekf.vparams, **estimator)
        f.ekf.vert = VerticalFilter(f.ekf.vparams)
    if hint:
        hint_from_estimator(f)
    trace: list[tuple[float, float, bool, str]] = []  # (t, identified hover, converged, phase)

    def watch(fl: BatchFlight) -> None:
        if fl.sim.core.steps % 100 == 0:
            ident = fl.ekf.vert.identity()
            trace.append((fl.t, ident.hover_thrust, ident.converged, fl.seq.phase.value))

    f.hooks.append(watch)
    wait_boot(f, 6.0)
    wall0 = time.perf_counter()
    f.fly(timeout_s=240.0)
    s = analysis.analyse(f.record)
    true_hover = params.hover_thrust()
    t0 = f.seq.takeoff_t
    flying = [r for r in trace if t0 is not None and r[0] >= t0 and r[3] == "MISSION"]
    # from take-off until the identified hover stays within WITHIN of the truth (for the rest of the mission)
    t_within = None
    for r in reversed(flying):
        if not (math.isfinite(r[1]) and abs(r[1] - true_hover) <= WITHIN):
            break
        t_within = r[0] - t0
    first_conv = next((r[0] - t0 for r in flying if r[2]), None)
    ident = f.ekf.vert.identity()
    last = flying[-1] if flying else None
    est = s.get("estimator_rmse") or {}
    return {
        "vehicle": name,
        "params": VEHICLES[name],
        "thrust_to_weight": 4.0 * params.max_thrust_n / (params.mass_kg * params.gravity_m_s2),
        "hover_true": true_hover,
        "hover_identified": last[1] if last else None,
        "hover_identified_converged": bool(last[2]) if last else False,
        "time_to_within_0.02_s": t_within,
        "time_to_converged_s": first_conv,
        "drag_true_1_s": params.drag_n_per_m_s / params.mass_kg,
        "drag_identified_1_s": ident.drag_z_1_s,
        "thrust_to_weight_identified": ident.thrust_to_weight,
        "hover_rms_m": s.get("hover_rms_m"),
        "step_overshoot_pct": s.get("step_overshoot_pct"),
        "settling_s": s.get("settling_s"),
        "touchdown_speed_m_s": s.get("touchdown_speed_m_s"),
        "estimate_z_rmse_m": est.get("z_m"),
        "estimate_vz_rmse_m_s": est.get("vz_m_s"),
        "checks": s.get("checks"),
        "mission_success": f.seq.success,
        "reason": f.seq.reason,
        "thrust_gain_identified": f.ekf.vert.thrust_gain_identified,
        "thrust_gain_relearns": f.ekf.vert.thrust_gain_relearns,
        "wall_s": round(time.perf_counter() - wall0, 2),
    }


def _fly_args(args: tuple) -> dict:
    return fly(*args)


def table(rows: list[dict]) -> str:
    """The grid as a markdown table."""

    def n(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    out = ["| vehicle | T/W | hover true / identified | time to 0.02 s | hold RMS m | overshoot % | settling s | "
           "touchdown m/s | drag true / id 1/s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['vehicle']} | {r['thrust_to_weight']:.2f} | {r['hover_true']:.3f} / "
                   f"{n(r['hover_identified'], '.3f')} | {n(r['time_to_within_0.02_s'], '.1f')} | "
                   f"{n(r['hover_rms_m'], '.3f')} | {n(r['step_overshoot_pct'], '.1f')} | "
                   f"{n(r['settling_s'], '.2f')} | "
                   f"{n(r['touchdown_speed_m_s'], '.2f')} | {r['drag_true_1_s']:.2f} / "
                   f"{n(r['drag_identified_1_s'], '.2f')} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=SEED, help=f"sim seed ({SEED})")
    p.add_argument("--jobs", type=int, default=2, help="flights in parallel (2)")
    p.add_argument("--vehicles", default="", help="comma-separated names (default: all; --list shows them)")
    p.add_argument("--list", action="store_true", help="print the vehicles and exit")
    p.add_argument("--no-hint", action="store_true", help="the controller without the identified hover thrust")
    p.add_argument("--estimator-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a VerticalParams field for this run (experiments)")
    p.add_argument("--table", action="store_true", help="also print the grid as a markdown table (stderr)")
    args = p.parse_args(argv)
    if args.list:
        print(json.dumps(VEHICLES, indent=2))
        return 0
    names = [v for v in args.vehicles.split(",") if v] or list(VEHICLES)
    unknown = [v for v in names if v not in VEHICLES]
    if unknown:
        p.error(f"unknown vehicles {unknown}; --list shows them")
    est: dict = {}
    for item in args.estimator_param:
        k, _, v = item.partition("=")
        est[k] = json.loads(v)
    wall0 = time.perf_counter()
    jobs = [(name, args.seed, not args.no_hint, est) for name in names]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            rows = list(ex.map(_fly_args, jobs))
    else:
        rows = [_fly_args(j) for j in jobs]
    goals = analysis.Goals()

    def ok(r: dict) -> bool:
        return bool(r["checks"] and all(r["checks"][k] for k in ("hover_rms", "step_overshoot", "settling",
                                                                  "touchdown_speed", "landed_disarmed"))
                    and r["time_to_within_0.02_s"] is not None and r["time_to_within_0.02_s"] <= 5.0)

    doc = {
        "report": "vehicle identification and the vertical loop across the envelope (batch sim, ground truth)",
        "mission": str(MISSION.relative_to(ROOT)),
        "seed": args.seed,
        "hint": not args.no_hint,
        "estimator_params": est,
        "goals": {"hover_rms_m": goals.hover_rms_m, "step_overshoot_pct": goals.step_overshoot_pct,
                  "settling_s": goals.settling_s, "touchdown_speed_m_s": goals.touchdown_speed_m_s,
                  "hover_identified_within": WITHIN, "hover_identified_by_s": 5.0},
        "vehicles": rows,
        "all_pass": all(ok(r) for r in rows),
        "failing": [r["vehicle"] for r in rows if not ok(r)],
        "wall_s": round(time.perf_counter() - wall0, 1),
    }
    print(json.dumps(doc, indent=2, default=str))
    if args.table:
        print(table(rows), file=sys.stderr)
    return 0 if doc["all_pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

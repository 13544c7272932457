"""Flight quality of the controller in the sim (a report, not a timed test): JSON + PNG.

    python bench/report_controller.py [--out out/controller] [--seeds 3] [--quick]

Flies ``services/controller/missions/quality.toml`` (take off to 5 m, hold 22 s, step to 2 m,
hold, step 2 m -> 5 m, hold, land) with the controller's sequencer in the loop of the
socket-free sim (``services.sim.batch.BatchSim``, default noise), the estimate from the
project's EKF core (see ``harness.simflight``), and judges it on ground truth by the
same analysis and goals as every ``flightstack sitl`` flight (``services.cli.sitl.analysis``): hover
RMS over the last 20 s of the longest hold, overshoot and 2 % settling of every step (the worst
counts), touchdown speed, first streamed setpoint to armed in OFFBOARD (PX4's 1 Hz heartbeat
modelled: the status shows mode and armed bit only on a heartbeat).

Three "cold start" flights start the controller together with PX4's boot: as configured (it
streams once PX4 reports its pre-arm checks passing, SYS_STATUS PREARM_CHECK), with that report
hidden (an autopilot that does not send it: the controller waits until PX4 has been up 5.5 s),
and with the report hidden and that wait off, so PX4 refuses arming for its first seconds
("Preflight Fail: heading estimate not stable") and the retries and their reasons show.
Prints the JSON document; writes report.json and report.png.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from harness.simflight import BatchFlight, rms, wait_boot
from services.cli.sitl import analysis
from services.cli.sitl.analysis import Goals
from services.controller.mission import load_mission, mission_from_dict
from services.controller.sequencer_config import SequencerConfig

ROOT = Path(__file__).resolve().parents[1]

GOALS = Goals()  # the flight quality goals, the same as every flightstack sitl flight's


def analyse(flight: BatchFlight, hover_window_s: float) -> dict:
    """The flight judged by services.cli.sitl.analysis (as summary.json judges a recorded flight),
    plus what only the batch flight knows: the sequencer's timeline, the commands and PX4's texts,
    the thrust and the hover estimate."""
    log = flight.log
    res = flight.seq.result()
    summary = analysis.analyse(flight.record, Goals(hover_window_s=hover_window_s))
    out: dict = {"estimate_source": flight.estimate_source}
    out["mission"] = {"success": res.success, "phase": res.phase, "reason": res.reason,
                      "steps_completed": res.steps_completed, "steps_total": res.steps_total}
    out["summary"] = {k: v for k, v in summary.items() if k != "goals"}
    out["timeline"] = [{"t_s": round(t, 3), "phase": p, "reason": r} for (t, p, r) in flight.seq.timeline]
    window = summary.get("hover_window_t_s")
    if window:
        a, b = window
        truth0 = log.truth[0]
        inside = [s for s in log.samples if a <= s.t <= b]
        zg = flight.seq.z_ground
        out["hover_extra"] = {
            "rms_error_vs_estimate_m": rms([(zg - s.z_est) - summary["hover_altitude_m"] for s in inside]),
            "hover_estimate_mean": sum(s.hover for s in inside) / max(1, len(inside)),
            "xy_drift_max_m": max((math.hypot(s.x - truth0.x, s.y - truth0.y) for s in log.truth if a <= s.t <= b),
                                  default=None)}
    if log.first_setpoint_t is not None and log.status_armed_offboard_t is not None:
        out["arming_seen_in_status_s"] = log.status_armed_offboard_t - log.first_setpoint_t
    out["sequencer_setpoint_to_arm_accepted_s"] = res.first_setpoint_to_armed_s
    out["touchdown_vz_estimated_m_s"] = res.touchdown_vz_m_s
    out["texts"] = [t for _, t in log.texts]
    out["commands"] = [{"t_s": round(t, 3), "command": c, "mode": m, "result": r, "texts": tx}
                       for (t, c, m, r, tx) in log.commands]
    thr = [s.thrust for s in log.samples if s.phase in ("MISSION", "LAND") and math.isfinite(s.thrust)]
    out["thrust"] = {"min": min(thr) if thr else None, "max": max(thr) if thr else None,
                     "hover_estimate_at_end": flight.seq.alt.hover,
                     "hover_true": flight.sim.params.hover_thrust()}
    return out


def fly(seed: int, mission, boot_wait_s: float, **kw) -> BatchFlight:
    f = BatchFlight(mission, seed=seed, **kw)
    if boot_wait_s > 0:
        wait_boot(f, boot_wait_s)
    f.fly(timeout_s=240.0)
    return f


def plot(flight: BatchFlight, cold: BatchFlight | None, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = flight.log
    z0 = log.truth[0].z
    zg = flight.seq.z_ground if flight.seq.z_ground is not None else z0
    fig, ax = plt.subplots(4, 1, figsize=(11, 12), constrained_layout=True)
    ax[0].plot([s.t for s in log.truth], [z0 - s.z for s in log.truth], label="altitude (truth)", lw=1.2)
    ax[0].plot([s.t for s in log.samples], [zg - s.z_est for s in log.samples], label="altitude (estimate)", lw=0.8)
    ax[0].plot([s.t for s in log.samples], [zg - s.z_sp for s in log.samples], "--", label="setpoint", lw=1.0)
    for t, _p, _r in flight.seq.timeline:
        ax[0].axvline(t, color="0.85", lw=0.6)
    ax[0].set_ylabel("m above take-off")
    ax[0].set_title(f"controller in the batch sim: {flight.seq.reason}")
    ax[0].legend(loc="upper right")
    steps = analysis.analyse(flight.record)["steps"]
    if steps:  # the last step (quality.toml: 2 m -> 5 m), with the goals' band and limits
        st = steps[-1]
        t0, to_m, size = st["t0_s"], st["to_m"], abs(st["to_m"] - st["from_m"])
        band, over = GOALS.settling_band * size, GOALS.step_overshoot_pct / 100 * size
        seg = [s for s in log.truth if t0 - 1 <= s.t <= t0 + 8]
        ax[1].plot([s.t - t0 for s in seg], [z0 - s.z for s in seg], label="truth")
        ax[1].axhspan(to_m - band, to_m + band, color="g", alpha=0.15, label=f"{GOALS.settling_band:.0%} band")
        ax[1].axhline(to_m + over * (1 if to_m > st["from_m"] else -1), color="r", lw=0.6, ls=":",
                      label=f"{GOALS.step_overshoot_pct:g} % overshoot")
        ax[1].axvline(GOALS.settling_s, color="r", lw=0.6, ls="--", label=f"{GOALS.settling_s:g} s")
        ax[1].set_xlabel(f"s after the {st['from_m']:g} m -> {to_m:g} m step")
        ax[1].set_ylabel("m")
        ax[1].legend(loc="lower right")
    ax[2].plot([s.t for s in log.samples], [s.thrust for s in log.samples], label="thrust", lw=0.8)
    ax[2].plot([s.t for s in log.samples], [s.hover for s in log.samples], label="hover estimate", lw=1.2)
    ax[2].axhline(flight.sim.params.hover_thrust(), color="k", lw=0.6, ls=":", label="true hover thrust")
    ax[2].set_ylim(0, 0.9)
    ax[2].set_ylabel("normalised thrust")
    ax[2].legend(loc="upper right")
    ax[3].plot([s.t for s in log.truth], [s.x - log.truth[0].x for s in log.truth], label="x (truth)")
    ax[3].plot([s.t for s in log.truth], [s.y - log.truth[0].y for s in log.truth], label="y (truth)")
    ax[3].set_ylabel("m from start")
    ax[3].set_xlabel("sim time, s")
    ax[3].legend(loc="upper right")
    if cold is not None:  # the flight without the boot wait
        retries = [r for _, _p, r in cold.seq.timeline if "retry" in r]
        armed = cold.log.armed_offboard_t
        first = retries[0].split(";")[0] if retries else "no refusal"
        ax[3].set_title(f"cold start without pre-arm report or boot wait: {len(retries)} refusal(s), "
                        f"'{first}', armed in OFFBOARD at {armed if armed is None else round(armed, 2)} s",
                        fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "out" / "controller"), help="output folder (out/controller)")
    p.add_argument("--seeds", type=int, default=3, help="number of seeded flights (3)")
    p.add_argument("--noise", type=float, default=1.0, help="sim noise scale (1.0 = default noise)")
    p.add_argument("--quick", action="store_true", help="one seed, 8 s hover window, no cold start")
    args = p.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    hover_window = 8.0 if args.quick else 20.0
    if args.quick:
        mission = mission_from_dict({"name": "quality-quick", "position_hold": True, "steps": [
            {"takeoff": 5.0}, {"hold": hover_window + 2}, {"altitude": 2.0}, {"hold": 4.0}, {"altitude": 5.0},
            {"hold": 6.0}, {"land": True}]})
    else:
        mission = load_mission(ROOT / "services" / "controller" / "missions" / "quality.toml")
    seeds = 1 if args.quick else max(1, args.seeds)
    wall0 = time.perf_counter()
    flights = []
    for seed in range(1, seeds + 1):
        # the phase of PX4's 1 Hz heartbeat relative to the controller start differs per flight
        f = fly(seed, mission, boot_wait_s=6.0, noise=args.noise, heartbeat_phase_s=(0.37 * seed) % 1.0)
        flights.append((seed, f, analyse(f, hover_window)))
    cold = None
    cold_doc = {}
    if not args.quick:
        short = mission_from_dict({"name": "cold", "steps": [{"takeoff": 2.0}, {"hold": 3.0}, {"land": True}]})
        # the controller started together with PX4: as configured (waits for PX4's pre-arm
        # report), without that report (the uptime guess), and without either (PX4 refuses
        # arming until its heading estimate is stable)
        variants = (("default", SequencerConfig(), True),
                    ("no_prearm_report", SequencerConfig(), False),
                    ("no_prearm_report_no_boot_wait", SequencerConfig(min_px4_uptime_s=0.0), False))
        for name, seqc, report in variants:
            f = fly(1, short, boot_wait_s=0.0, noise=args.noise, sequencer=seqc, report_prearm=report)
            a = analyse(f, hover_window)
            cold_doc[name] = {k: a[k] for k in ("mission", "timeline", "commands") if k in a}
            cold_doc[name]["time_to_offboard_s"] = a["summary"]["time_to_offboard_s"]
            if name == "no_prearm_report_no_boot_wait":
                cold = f

    def worst(key: str):
        vals = [a["summary"].get(key) for _, _, a in flights]
        if any(v is None or not math.isfinite(v) for v in vals):
            return None
        return max(vals)

    measured = {k: worst(k) for k in ("hover_rms_m", "step_overshoot_pct", "settling_s", "touchdown_speed_m_s",
                                      "time_to_offboard_s")}
    info = {"arming_seen_in_status_s": max((a.get("arming_seen_in_status_s") or math.nan for _, _, a in flights),
                                           default=None)}
    passes = {name: all(a["summary"]["checks"][name] for _, _, a in flights)
              for name in flights[0][2]["summary"]["checks"]}
    passes["missions_succeeded"] = all(a["mission"]["success"] for _, _, a in flights)
    doc = {
        "report": "controller flight quality (batch sim, ground truth)",
        "sim": {"noise": args.noise, "hover_thrust_true": flights[0][1].sim.params.hover_thrust(),
                "heartbeat_hz_modelled": 1.0, "setpoint_delay_ms": 2, "command_round_trip_ms": 20},
        "estimate_source": flights[0][1].estimate_source,
        "mission": mission.describe(),
        "seeds": seeds,
        "goals": {k: v for k, v in GOALS.__dict__.items()} | {"hover_window_s": hover_window},
        "measured_worst_over_seeds": measured,
        "measured_info": info,
        "pass": passes,
        "all_pass": all(passes.values()),
        "per_seed": {str(seed): a for seed, _, a in flights},
        "cold_start": cold_doc,
        "wall_s": time.perf_counter() - wall0,
    }
    (out_dir / "report.json").write_text(json.dumps(doc, indent=2, default=str))
    plot(flights[0][1], cold, out_dir / "report.png")
    doc["files"] = [str(out_dir / "report.json"), str(out_dir / "report.png")]
    print(json.dumps({k: v for k, v in doc.items() if k != "per_seed"}, indent=2, default=str))
    return 0 if doc["all_pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

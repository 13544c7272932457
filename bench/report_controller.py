"""Flight quality of the controller in the sim (a report, not a timed test): JSON + PNG.

    python bench/report_controller.py [--out out/controller] [--seeds 3] [--quick]

Flies ``services/controller/missions/quality.toml`` (take off to 5 m, hold 22 s, step to 2 m,
hold, step 2 m -> 5 m, hold, land) with the controller's sequencer in the loop of the
socket-free sim (``services.sim.batch.BatchSim``, default noise), the estimate from the
project's EKF core (see ``services.controller.simflight``), and measures against ground truth:

- hover at 5 m: altitude RMS error over 20 s (target <= 5 cm),
- step 2 m -> 5 m: overshoot (target <= 5 %) and 2 % settling time (target <= 5 s),
- touchdown vertical speed (target <= 0.5 m/s),
- time from the first streamed setpoint to PX4 armed in OFFBOARD (target <= 2.5 s), with
  PX4's 1 Hz heartbeat modelled (the status shows mode and armed bit only on a heartbeat).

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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.controller.mission import load_mission, mission_from_dict  # noqa: E402
from services.controller.sequencer import SequencerConfig  # noqa: E402
from services.controller.simflight import BatchFlight, rms, wait_boot  # noqa: E402

TARGETS = {"hover_rms_m": 0.05, "step_overshoot_pct": 5.0, "step_settling_s": 5.0, "touchdown_vz_m_s": 0.5,
           "setpoint_to_armed_s": 2.5}


def _step_index(flight: BatchFlight, name: str, nth: int = 0) -> tuple[float, float] | None:
    """(start, end) sim time of the nth mission step with that name."""
    tl = flight.seq.timeline
    hits = []
    for i, (t, _p, r) in enumerate(tl):
        if r.endswith(f": {name}"):
            end = next((tl[j][0] for j in range(i + 1, len(tl)) if tl[j][2] != r), flight.t)
            hits.append((t, end))
    return hits[nth] if len(hits) > nth else None


def analyse(flight: BatchFlight, hover_window_s: float) -> dict:
    log = flight.log
    truth = log.truth
    z0 = truth[0].z  # ground (truth) at the start
    out: dict = {"estimate_source": flight.estimate_source}
    res = flight.seq.result()
    out["mission"] = {"success": res.success, "phase": res.phase, "reason": res.reason,
                      "steps_completed": res.steps_completed, "steps_total": res.steps_total}
    out["timeline"] = [{"t_s": round(t, 3), "phase": p, "reason": r} for (t, p, r) in flight.seq.timeline]

    # hover at 5 m: the hold after the take-off, after 1 s of settling (or what there is)
    hold = _step_index(flight, "hold 22 s") or _step_index(flight, f"hold {hover_window_s + 2:g} s")
    if hold:
        a = hold[0] + 1.0
        b = min(hold[1], a + hover_window_s)
        err_truth = [(z0 - s.z) - 5.0 for s in truth if a <= s.t <= b]
        zg = flight.seq.z_ground
        err_est = [(zg - s.z_est) - 5.0 for s in log.samples if a <= s.t <= b]
        out["hover"] = {"window_s": [round(a, 2), round(b, 2)], "rms_error_truth_m": rms(err_truth),
                        "max_abs_error_truth_m": max(abs(e) for e in err_truth),
                        "mean_error_truth_m": sum(err_truth) / len(err_truth),
                        "rms_error_vs_estimate_m": rms(err_est),
                        "hover_estimate_mean": sum(s.hover for s in log.samples if a <= s.t <= b)
                        / max(1, sum(1 for s in log.samples if a <= s.t <= b)),
                        "xy_drift_max_m": max(math.hypot(s.x - truth[0].x, s.y - truth[0].y)
                                              for s in truth if a <= s.t <= b)}

    # the step 2 m -> 5 m: second "altitude 5 m" step
    step = _step_index(flight, "altitude 5 m")
    if step:
        t0 = step[0]
        # until the vehicle is asked to do something else (the landing after the hold)
        t_end = min([t0 + 15.0] + [t for (t, ph, _r) in flight.seq.timeline if t > t0 and ph != "MISSION"])
        seg = [s for s in truth if t0 <= s.t <= t_end]
        alt = [(s.t - t0, z0 - s.z) for s in seg]
        start_alt = alt[0][1]
        amp = 5.0 - start_alt
        peak = max(a for _, a in alt)
        band = 0.02 * 3.0
        outside = [t for t, a in alt if abs(a - 5.0) > band]
        settle = outside[-1] if outside else 0.0
        rise = next((t for t, a in alt if a >= start_alt + 0.9 * amp), math.nan)
        out["step"] = {"from_m": start_alt, "to_m": 5.0, "overshoot_pct": max(0.0, (peak - 5.0) / 3.0 * 100),
                       "peak_m": peak, "settling_2pct_s": settle, "rise_10_90_s": rise,
                       "band_m": band, "observed_s": alt[-1][0],
                       "settled": not outside or outside[-1] < alt[-1][0] - 1.0}

    # touchdown: truth vertical speed in the last 0.3 s before ground contact during LAND
    land = next((t for (t, p, _r) in flight.seq.timeline if p == "LAND"), None)
    if land is not None:
        contact = next((s.t for s in truth if s.t > land and s.on_ground), None)
        if contact is not None:
            vz = max(s.vz for s in truth if contact - 0.3 <= s.t <= contact)
            out["touchdown"] = {"t_s": contact, "vz_truth_m_s": vz, "vz_estimated_m_s": res.touchdown_vz_m_s}
    # arming time
    if log.first_setpoint_t is not None and log.armed_offboard_t is not None:
        out["arming"] = {"first_setpoint_t_s": log.first_setpoint_t, "armed_in_offboard_t_s": log.armed_offboard_t,
                         "setpoint_to_armed_s": log.armed_offboard_t - log.first_setpoint_t,
                         "setpoint_to_armed_seen_in_status_s": (log.status_armed_offboard_t - log.first_setpoint_t
                                                                if log.status_armed_offboard_t else None),
                         "sequencer_setpoint_to_arm_accepted_s": res.first_setpoint_to_armed_s}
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
    step = _step_index(flight, "altitude 5 m")
    if step:
        t0 = step[0]
        seg = [s for s in log.truth if t0 - 1 <= s.t <= t0 + 8]
        ax[1].plot([s.t - t0 for s in seg], [z0 - s.z for s in seg], label="truth")
        ax[1].axhspan(5 - 0.06, 5 + 0.06, color="g", alpha=0.15, label="2 % band")
        ax[1].axhline(5 + 0.15, color="r", lw=0.6, ls=":", label="5 % overshoot")
        ax[1].axvline(5.0, color="r", lw=0.6, ls="--", label="5 s")
        ax[1].set_xlabel("s after the 2 m -> 5 m step")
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
            cold_doc[name] = {k: a[k] for k in ("mission", "timeline", "commands", "arming") if k in a}
            if name == "no_prearm_report_no_boot_wait":
                cold = f

    def worst(key: str, sub: str, fn=max):
        vals = [a[key][sub] for _, _, a in flights if key in a]
        return fn(vals) if len(vals) == len(flights) else None

    measured = {
        "hover_rms_m": worst("hover", "rms_error_truth_m"),
        "step_overshoot_pct": worst("step", "overshoot_pct"),
        "step_settling_s": worst("step", "settling_2pct_s"),
        "touchdown_vz_m_s": worst("touchdown", "vz_truth_m_s"),
        "setpoint_to_armed_s": worst("arming", "setpoint_to_armed_s"),
    }
    info = {"setpoint_to_armed_seen_in_status_s": worst("arming", "setpoint_to_armed_seen_in_status_s")}
    passes = {k: (v is not None and v <= TARGETS[k]) for k, v in measured.items()}
    passes["missions_succeeded"] = all(a["mission"]["success"] for _, _, a in flights)
    doc = {
        "report": "controller flight quality (batch sim, ground truth)",
        "sim": {"noise": args.noise, "hover_thrust_true": flights[0][1].sim.params.hover_thrust(),
                "heartbeat_hz_modelled": 1.0, "setpoint_delay_ms": 2, "command_round_trip_ms": 20},
        "estimate_source": flights[0][1].estimate_source,
        "mission": mission.describe(),
        "seeds": seeds,
        "targets": TARGETS,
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

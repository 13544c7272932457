"""Estimator accuracy report: both models side by side against the sim's ground truth.

    python bench/report_estimator.py            # 5 seeded flights of ~60 s -> out/estimator/
    python bench/report_estimator.py --quick    # 3 shorter flights
    python bench/report_estimator.py --altimeter baro
    python bench/report_estimator.py --noise 3    # sim noise x3 (robustness; the goals are for noise 1)

Flight: ``services.sim.batch.BatchSim`` (plant + emulated PX4, seeded noise, gyro/accel biases),
flown open loop in attitude with a simple altitude PD on the truth (a data generator only):
take-off, hover, +-10 deg roll and pitch steps, climbs and descents (with tilts during them),
a yaw turn, hover. The estimators run on the sim's ImuSample + LocalPosition (or BaroAltitude)
exactly as the service feeds them; estimates are compared with GroundTruth at the instants where
an IMU sample and a truth sample coincide (every 20 ms), from arming to the end.

Consistency (NEES over roll, pitch, z, vz with their 4x4 marginal covariance): the Monte-Carlo
test of Bar-Shalom et al. (Estimation with Applications to Tracking and Navigation, 5.4.2): at
each instant the NEES averaged over the M seeded flights must lie inside the two-sided 95 %
band [chi2_0.025(4M)/M, chi2_0.975(4M)/M]; the goal is that it does for >= 95 % of the instants
(what a consistent filter gives). The single-run per-sample band [chi2_0.025(4), chi2_0.975(4)]
coverage is reported too.

Writes ``report.json`` and ``report.png`` to the output folder (default ``out/estimator/``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from schemas.messages import BaroAltitude, GroundTruth, ImuSample, LocalPosition
from services.estimator.convert import feed_baro, feed_imu, feed_local_position
from services.estimator.ekf import make_ekf
from services.estimator.models import MODELS, default_params

GOALS = {"roll_deg": 0.5, "pitch_deg": 0.5, "z_m": 0.05, "vz_m_s": 0.05}
NEES_COVERAGE_GOAL = 0.95
IDX = (0, 1, 3, 4)  # roll, pitch, z, vz


def chi2_ppf(p: float, k: int) -> float:
    """Chi-square quantile (Wilson-Hilferty, refined by a few Newton steps on the exact CDF)."""
    from math import exp, lgamma, log, sqrt

    def cdf(x: float) -> float:  # regularised lower incomplete gamma P(k/2, x/2), series / continued fraction
        a, xx = k / 2.0, x / 2.0
        if xx <= 0:
            return 0.0
        if xx < a + 1:
            s = term = 1.0 / a
            n = a
            for _ in range(1000):
                n += 1
                term *= xx / n
                s += term
                if abs(term) < 1e-15 * s:
                    break
            return s * exp(-xx + a * log(xx) - lgamma(a))
        b, c, d = xx + 1 - a, 1e300, 1 / (xx + 1 - a)
        h = d
        for i in range(1, 1000):
            an = -i * (i - a)
            b += 2
            d = an * d + b
            d = 1e-300 if abs(d) < 1e-300 else d
            c = b + an / c
            c = 1e-300 if abs(c) < 1e-300 else c
            d = 1 / d
            h *= d * c
            if abs(d * c - 1) < 1e-15:
                break
        return 1 - exp(-xx + a * log(xx) - lgamma(a)) * h

    # Wilson-Hilferty start
    from statistics import NormalDist

    z = NormalDist().inv_cdf(p)
    x = k * (1 - 2 / (9 * k) + z * sqrt(2 / (9 * k))) ** 3
    for _ in range(50):
        pdf = exp((k / 2 - 1) * log(x) - x / 2 - (k / 2) * log(2) - lgamma(k / 2))
        step = (cdf(x) - p) / pdf
        x = max(x - step, x / 10)
        if abs(step) < 1e-12 * x:
            break
    return x


# --- the flight ---------------------------------------------------------------------------------


def q_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


# (duration s, z setpoint at the end (NED m), roll deg, pitch deg, yaw rate deg/s); z ramps linearly
PROFILE = [
    (2.0, 0.0, 0, 0, 0),  # on the ground, armed
    (3.0, -2.0, 0, 0, 0),  # take-off to 2 m
    (3.0, -2.0, 0, 0, 0),  # hover
    (3.0, -2.0, 10, 0, 0),  # roll step +10
    (3.0, -2.0, 0, 0, 0),
    (3.0, -2.0, 0, -10, 0),  # pitch step -10
    (3.0, -2.0, 0, 0, 0),
    (4.0, -5.0, 0, 0, 0),  # climb 3 m
    (2.0, -5.0, 0, 0, 0),
    (3.0, -5.0, -10, 0, 0),  # roll step -10
    (3.0, -5.0, 0, 10, 0),  # to pitch +10
    (3.0, -5.0, 0, 0, 0),
    (5.0, -5.0, 0, 0, 18),  # yaw turn 90 deg
    (4.0, -3.0, 7, -7, 0),  # descend 2 m tilted
    (3.0, -3.0, 0, 0, 0),
    (4.0, -6.0, -7, 7, 0),  # climb 3 m tilted
    (3.0, -6.0, 0, 0, 0),
    (5.0, -2.0, 0, 0, 0),  # descend 4 m
    (4.0, -2.0, 0, 0, 0),  # hover
]
QUICK_PROFILE = [PROFILE[i] for i in (0, 1, 2, 3, 4, 5, 6, 7, 9, 11, 13, 17, 18)]


def fly(seed: int, profile, altimeter: str, noise: float = 1.0) -> tuple[list, dict]:
    from services.sim.batch import BatchSim

    outputs = {"imu", "truth", "local_position" if altimeter == "local_position" else "baro"}
    sim = BatchSim(seed=seed, noise=noise, boot_arming_delay_s=0.5, outputs=outputs)
    msgs = sim.run_for(1.0)
    sim.set_attitude_target((1.0, 0.0, 0.0, 0.0), thrust=0.0)
    r1 = sim.command("set_mode", mode="OFFBOARD")
    r2 = sim.command("arm")
    if r1[0] != 0 or r2[0] != 0:
        raise RuntimeError(f"sim refused offboard/arm: {r1} {r2}")
    t_arm_us = sim.time_us
    hover = sim.params.hover_thrust()
    t = 0.0
    z_prev = 0.0
    yaw = 0.0
    for dur, z_end, roll, pitch, yaw_rate in profile:
        steps = round(dur * 100)
        for k in range(steps):
            frac = (k + 1) / steps
            z_sp = z_prev + (z_end - z_prev) * frac
            tr = sim.truth
            z, vz = tr.position_ned_m[2], tr.velocity_ned_m_s[2]
            r, p = math.radians(roll), math.radians(pitch)
            yaw += math.radians(yaw_rate) * 0.01
            thr = hover * (1.0 + 1.5 * (z - z_sp) + 1.2 * vz) / (math.cos(r) * math.cos(p))
            sim.set_attitude_target(q_from_euler(r, p, yaw), thrust=min(max(thr, 0.05), 0.95))
            msgs += sim.step(10)
            t += 0.01
        z_prev = z_end
    return msgs, {"seed": seed, "t_arm_us": t_arm_us, "duration_s": sim.time_s, "messages": len(msgs)}


# --- replay and evaluation ------------------------------------------------------------------------


def replay(msgs, model: str, altimeter: str, params=None):
    e = make_ekf(model, params or default_params(model, **({"alt_meas_m": 0.15} if altimeter == "baro" else {})))
    truth = {m.t_us: m for m in msgs if isinstance(m, GroundTruth)}
    rows = []
    for m in msgs:
        if isinstance(m, ImuSample):
            feed_imu(e, m)
            tr = truth.get(m.t_us)
            if tr is not None and e.initialised:
                x = e.state()
                n = len(x)
                P = e.covariance()
                rows.append((m.t_us, x[0], x[1], x[2], x[3], x[4], tr.roll_rad, tr.pitch_rad,
                             tr.angular_velocity_frd_rad_s[2], tr.position_ned_m[2], tr.velocity_ned_m_s[2],
                             [[P[i * n + j] for j in IDX] for i in IDX]))
        elif isinstance(m, LocalPosition) and altimeter == "local_position":
            feed_local_position(e, m)
        elif isinstance(m, BaroAltitude) and altimeter == "baro":
            feed_baro(e, m)
    return e, rows


def evaluate(rows, t_from_us: int):
    rr = [r for r in rows if r[0] >= t_from_us]
    t = np.array([r[0] for r in rr]) * 1e-6
    est = np.array([[r[1], r[2], r[3], r[4], r[5]] for r in rr])
    tru = np.array([[r[6], r[7], r[8], r[9], r[10]] for r in rr])
    err = est - tru
    P = np.array([r[11] for r in rr])
    e4 = err[:, [0, 1, 3, 4]]
    nees = np.einsum("ni,nij,nj->n", e4, np.linalg.inv(P), e4)
    sd = np.sqrt(np.array([np.diag(p) for p in P]))
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    mx = np.max(np.abs(err), axis=0)
    deg = 180 / math.pi
    out = {
        "samples": len(rr),
        "rmse": {"roll_deg": float(rms[0] * deg), "pitch_deg": float(rms[1] * deg),
                 "yaw_rate_deg_s": float(rms[2] * deg), "z_m": float(rms[3]), "vz_m_s": float(rms[4])},
        "max_abs_error": {"roll_deg": float(mx[0] * deg), "pitch_deg": float(mx[1] * deg),
                          "yaw_rate_deg_s": float(mx[2] * deg), "z_m": float(mx[3]), "vz_m_s": float(mx[4])},
        "mean_normalised_error_sq": {k: float(np.mean((e4[:, i] / sd[:, i]) ** 2))
                                     for i, k in enumerate(("roll", "pitch", "z", "vz"))},
        "nees_mean": float(np.mean(nees)),
    }
    lo, hi = chi2_ppf(0.025, 4), chi2_ppf(0.975, 4)
    out["nees_single_run_band"] = [lo, hi]
    out["nees_single_run_inside_frac"] = float(np.mean((nees >= lo) & (nees <= hi)))
    out["nees_single_run_above_frac"] = float(np.mean(nees > hi))
    return out, {"t": t, "est": est, "tru": tru, "err": err, "nees": nees, "sd": sd}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 shorter flights")
    ap.add_argument("--seeds", type=int, help="number of seeded flights (default 5, quick 3)")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--altimeter", choices=("local_position", "baro"), default="local_position")
    ap.add_argument("--noise", type=float, default=1.0, help="sim noise scale (default 1; the goals are for 1)")
    ap.add_argument("--out", default="out/estimator", help="output folder (default out/estimator)")
    ap.add_argument("--no-plot", action="store_true")
    a = ap.parse_args(argv)
    t_wall = time.perf_counter()
    n_seeds = a.seeds or (3 if a.quick else 5)
    profile = QUICK_PROFILE if a.quick else PROFILE
    seeds = list(range(a.first_seed, a.first_seed + n_seeds))
    per_seed: dict[str, list] = {m: [] for m in MODELS}
    series: dict[str, list] = {m: [] for m in MODELS}
    flights = []
    health = {m: [] for m in MODELS}
    for s in seeds:
        msgs, info = fly(s, profile, a.altimeter, a.noise)
        flights.append(info)
        for model in MODELS:
            e, rows = replay(msgs, model, a.altimeter)
            ev, ser = evaluate(rows, info["t_arm_us"])
            ev["seed"] = s
            per_seed[model].append(ev)
            series[model].append(ser)
            h = e.health()
            health[model].append({k: h[k] for k in ("imu_steps", "accel_updates", "accel_skipped", "gated",
                                                    "alt_updates", "alt_resets", "rejected_imu", "diverged")})
    # pooled RMSE over all seeds, and the Monte-Carlo NEES test
    report: dict = {"report": "estimator", "altimeter": a.altimeter, "noise": a.noise, "seeds": seeds,
                    "profile": [list(p) for p in profile], "flights": flights, "goals_default": GOALS,
                    "models": {}}
    m_runs = len(seeds)
    lo_mc, hi_mc = chi2_ppf(0.025, 4 * m_runs) / m_runs, chi2_ppf(0.975, 4 * m_runs) / m_runs
    for model in MODELS:
        n = min(len(s["t"]) for s in series[model])
        err = np.concatenate([s["err"] for s in series[model]])
        rms = np.sqrt(np.mean(err ** 2, axis=0))
        deg = 180 / math.pi
        anees = np.mean([s["nees"][:n] for s in series[model]], axis=0)
        inside = float(np.mean((anees >= lo_mc) & (anees <= hi_mc)))
        pooled = {"roll_deg": float(rms[0] * deg), "pitch_deg": float(rms[1] * deg),
                  "yaw_rate_deg_s": float(rms[2] * deg), "z_m": float(rms[3]), "vz_m_s": float(rms[4])}
        entry = {
            "rmse_pooled": pooled,
            "rmse_worst_seed": {k: max(ev["rmse"][k] for ev in per_seed[model]) for k in pooled},
            "nees_monte_carlo": {"runs": m_runs, "band": [lo_mc, hi_mc], "inside_frac": inside,
                                 "above_frac": float(np.mean(anees > hi_mc)),
                                 "below_frac": float(np.mean(anees < lo_mc)), "mean": float(np.mean(anees)),
                                 "instants": int(n)},
            "per_seed": per_seed[model],
            "health": health[model],
        }
        if model == "default":
            goals = {f"{k}_rmse_le_{v}": bool(pooled[k] <= v) for k, v in GOALS.items()}
            goals["nees_monte_carlo_inside_95pct_band_ge_95pct"] = bool(inside >= NEES_COVERAGE_GOAL)
            entry["goals"] = goals
            entry["pass"] = all(goals.values())
        report["models"][model] = entry
    report["pass"] = report["models"]["default"]["pass"]
    report["params"] = {m: default_params(m).__dict__ for m in MODELS}
    report["wall_s"] = time.perf_counter() - t_wall
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    if not a.no_plot:
        plot(series, seeds, out / "report.png", lo_mc, hi_mc, a.altimeter)
    table = {m: {k: round(v, 4) for k, v in report["models"][m]["rmse_pooled"].items()} for m in MODELS}
    print(json.dumps({"out": str(out), "rmse_pooled": table,
                      "nees_mc_inside": {m: round(report["models"][m]["nees_monte_carlo"]["inside_frac"], 3)
                                         for m in MODELS},
                      "goals_default": report["models"]["default"]["goals"], "pass": report["pass"],
                      "wall_s": round(report["wall_s"], 1)}, indent=2))
    return 0


def plot(series, seeds, path: Path, lo_mc: float, hi_mc: float, altimeter: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    deg = 180 / math.pi
    s0 = {m: series[m][0] for m in MODELS}
    t = s0["default"]["t"]
    fig, ax = plt.subplots(4, 2, figsize=(15, 13), sharex=True)
    labels = [("roll (deg)", 0, deg), ("pitch (deg)", 1, deg), ("z NED (m)", 3, 1.0), ("vz NED (m/s)", 4, 1.0)]
    colors = {"seed": "tab:orange", "default": "tab:blue"}
    for row, (name, i, sc) in enumerate(labels):
        a = ax[row, 0]
        a.plot(t, s0["default"]["tru"][:, i] * sc, "k", lw=1.2, label="truth")
        for m in MODELS:
            a.plot(s0[m]["t"], s0[m]["est"][:, i] * sc, color=colors[m], lw=0.9, label=m)
        a.set_ylabel(name)
        a.grid(alpha=0.3)
        b = ax[row, 1]
        for m in MODELS:
            b.plot(s0[m]["t"], s0[m]["err"][:, i] * sc, color=colors[m], lw=0.8, label=f"{m} error")
        j = {0: 0, 1: 1, 3: 2, 4: 3}[i]
        sd = s0["default"]["sd"][:, j] * sc
        b.fill_between(t, -2 * sd, 2 * sd, color="tab:blue", alpha=0.15, label="default +-2 sigma")
        lim = {0: 1.5, 1: 1.5, 3: 0.05, 4: 0.05}[i]
        b.set_ylim(-lim * 2, lim * 2)
        b.set_ylabel(f"error {name}")
        b.grid(alpha=0.3)
    ax[0, 0].legend(loc="upper right", fontsize=8)
    ax[0, 1].legend(loc="upper right", fontsize=8)
    ax[3, 0].set_xlabel("sim time (s)")
    ax[3, 1].set_xlabel("sim time (s)")
    fig.suptitle(f"estimator vs ground truth, seed {seeds[0]} (altimeter: {altimeter})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    # NEES panel in a second file next to it
    fig, a = plt.subplots(figsize=(12, 4))
    for m in MODELS:
        n = min(len(s["t"]) for s in series[m])
        anees = np.mean([s["nees"][:n] for s in series[m]], axis=0)
        a.semilogy(series[m][0]["t"][:n], anees, color=colors[m], lw=0.8, label=f"{m}: NEES averaged over "
                   f"{len(series[m])} flights")
    a.axhspan(lo_mc, hi_mc, color="green", alpha=0.15, label="95 % band")
    a.set_xlabel("sim time (s)")
    a.set_ylabel("NEES (roll, pitch, z, vz)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path.with_name("report_nees.png"), dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())

"""The flight plot: altitude (truth, estimate, setpoint), vertical speed, thrust, and the
mode / sequencer phase timeline, on one shared time axis (seconds since the first sample)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from services.cli.sitl.analysis import Flight, horizontal_setpoints, takeoff_point


def _spans(times: list[float], labels: list[str]) -> list[tuple[float, float, str]]:
    spans: list[tuple[float, float, str]] = []
    for t, lab in zip(times, labels, strict=True):
        if spans and spans[-1][2] == lab:
            spans[-1] = (spans[-1][0], t, lab)
        else:
            if spans:
                spans[-1] = (spans[-1][0], t, spans[-1][2])
            spans.append((t, t, lab))
    return spans


def _altitude_setpoint(c) -> float:
    """Above the take-off point (the truth's frame), whoever flies."""
    return c.altitude_setpoint_m if np.isfinite(c.altitude_setpoint_m) else -c.z_setpoint_ned_m


def _mission_start_us(f: Flight) -> float:
    for c in f.controller:
        if c.phase == "MISSION":
            return float(c.pub_us)
    raise ValueError("the flight never reached its mission")


def plot_side_by_side(ours: Flight, px4: Flight, path: Path) -> Path:
    """Our flight and PX4's own position hold of the same mission, on the simulator's truth, each
    from its take-off: altitude, altitude error against the setpoint, and each estimator's height
    error (ours against EKF2)."""
    fig, (ax_alt, ax_err, ax_xy, ax_est) = plt.subplots(4, 1, figsize=(12, 12), sharex=True,
                                                        gridspec_kw={"height_ratios": [3, 2, 2, 2]})
    for f, name, color in ((ours, "our stack", "tab:blue"), (px4, "PX4 position hold", "tab:orange")):
        t0 = _mission_start_us(f)
        origin = takeoff_point(f.truth)
        ts_h, north, east = horizontal_setpoints(f.controller)
        if origin is not None and ts_h.size:
            th = np.array([g.pub_us for g in f.truth], dtype=float)
            sel = (th >= ts_h[0]) & (th <= ts_h[-1])
            idx = np.clip(np.searchsorted(ts_h, th[sel], side="right") - 1, 0, ts_h.size - 1)
            x = np.array([g.position_ned_m[0] for g in f.truth])[sel] - origin[0] - north[idx]
            y = np.array([g.position_ned_m[1] for g in f.truth])[sel] - origin[1] - east[idx]
            ax_xy.plot((th[sel] - t0) / 1e6, np.hypot(x, y), color=color, lw=1.0, label=name)
        tt = (np.array([g.pub_us for g in f.truth], dtype=float) - t0) / 1e6
        alt = np.array([-g.position_ned_m[2] for g in f.truth])
        ax_alt.plot(tt, alt, color=color, lw=1.4, label=f"{name}: truth")
        mission = [c for c in f.controller if c.phase == "MISSION" and np.isfinite(_altitude_setpoint(c))]
        if mission:
            tc = (np.array([c.pub_us for c in mission], dtype=float) - t0) / 1e6
            sp = np.array([_altitude_setpoint(c) for c in mission])
            if f is ours:
                ax_alt.step(tc, sp, where="post", color="tab:red", ls="--", lw=1.0, label="setpoint")
            sel = (tt >= tc[0]) & (tt <= tc[-1])
            idx = np.clip(np.searchsorted(tc, tt[sel], side="right") - 1, 0, len(sp) - 1)
            ax_err.plot(tt[sel], alt[sel] - sp[idx], color=color, lw=1.0, label=name)
        tr_t = np.array([g.t_us for g in f.truth], dtype=float)
        tr_z = np.array([g.position_ned_m[2] for g in f.truth])
        if f is ours and f.estimates:
            te = np.array([e.t_us for e in f.estimates], dtype=float)
            err = np.interp(te, tr_t, tr_z) - np.array([e.z_ned_m for e in f.estimates])
            tp = (np.array([e.pub_us for e in f.estimates], dtype=float) - t0) / 1e6
            ax_est.plot(tp, err, color="tab:blue", lw=0.8, label="our estimator: height error")
        if f.px4_local:
            tl = np.array([m.t_us for m in f.px4_local], dtype=float)
            err = np.interp(tl, tr_t, tr_z) - np.array([m.z_ned_m for m in f.px4_local])
            tp = (np.array([m.pub_us for m in f.px4_local], dtype=float) - t0) / 1e6
            ax_est.plot(tp, err, color="tab:orange" if f is px4 else "tab:purple", lw=0.8,
                        label=f"PX4 EKF2 height error ({name}'s flight)")
    ax_alt.set_ylabel("altitude (m, up)")
    ax_err.set_ylabel("truth - setpoint (m)")
    ax_xy.set_ylabel("horizontal distance from the point (m)")
    ax_est.set_ylabel("estimate - truth (m, up)")
    ax_est.set_xlabel("time since take-off (s)")
    for ax in (ax_alt, ax_err, ax_xy, ax_est):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    ax_err.axhline(0.0, color="k", lw=0.6)
    ax_est.axhline(0.0, color="k", lw=0.6)
    fig.suptitle("Our stack against PX4's own offboard position hold, same mission, on SIH's ground truth")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_latency(ax, reports: list, ts) -> None:
    """The loop's latency per second (the bridge's window): IMU datagram in -> setpoint out, and the
    estimator's and controller's hops (each with the Zenoh hop into it)."""
    ax.set_ylabel("loop latency (ms)")
    ax.grid(alpha=0.3)
    if not reports:
        ax.text(0.5, 0.5, "no traced setpoint", transform=ax.transAxes, ha="center", va="center", fontsize=8)
        return
    t = ts(reports)
    for hop, stat, style in (("total", "p99_us", dict(color="tab:red", lw=1.0, label="IMU in -> setpoint out, p99")),
                             ("total", "p50_us", dict(color="k", lw=1.2, label="IMU in -> setpoint out, p50")),
                             ("estimator", "p50_us", dict(color="tab:blue", lw=0.8, label="estimator hop, p50")),
                             ("controller", "p50_us", dict(color="tab:green", lw=0.8, label="controller hop, p50"))):
        ax.plot(t, [getattr(r.window[hop], stat) / 1000 for r in reports], **style)
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=8)


def _plot_horizontal(ax, f: Flight, ts) -> None:
    """North and east of the take-off point: truth, the mission's point, and our estimate (its
    own origin moved onto the truth's at the take-off)."""
    ax.set_ylabel("north / east of take-off (m)")
    origin = takeoff_point(f.truth)
    if origin is None:
        return
    tt = ts(f.truth)
    for i, (axis, color) in enumerate((("north", "k"), ("east", "tab:gray"))):
        ax.plot(tt, [g.position_ned_m[i] - origin[i] for g in f.truth], color=color, lw=1.3, label=f"{axis}: truth")
    mission = [c for c in f.controller if np.isfinite(c.north_setpoint_m)]
    if mission:
        tc = ts(mission)
        ax.step(tc, [c.north_setpoint_m for c in mission], where="post", color="tab:red", ls="--", lw=0.9,
                label="north: setpoint")
        ax.step(tc, [c.east_setpoint_m for c in mission], where="post", color="tab:pink", ls="--", lw=0.9,
                label="east: setpoint")
    est = [e for e in f.estimates if e.horizontal.valid and np.isfinite(e.x_ned_m)]
    if est:
        t_truth = np.array([g.t_us for g in f.truth], dtype=float)
        # our frame onto the truth's at our first valid estimate
        k = int(np.clip(np.searchsorted(t_truth, est[0].t_us), 0, len(f.truth) - 1))
        dx = f.truth[k].position_ned_m[0] - origin[0] - est[0].x_ned_m
        dy = f.truth[k].position_ned_m[1] - origin[1] - est[0].y_ned_m
        te = ts(est)
        ax.plot(te, [e.x_ned_m + dx for e in est], color="tab:blue", lw=0.8, label="north: our estimate")
        ax.plot(te, [e.y_ned_m + dy for e in est], color="tab:cyan", lw=0.8, label="east: our estimate")


def plot_flight(f: Flight, path: Path, title: str = "") -> Path:
    starts = [x[0].pub_us for x in (f.truth, f.estimates, f.vehicle, f.controller) if x]
    if not starts:
        raise ValueError("nothing to plot: the recording holds no truth, estimate, status or controller data")
    t0 = min(starts)

    def ts(items) -> np.ndarray:
        return (np.array([m.pub_us for m in items], dtype=float) - t0) / 1e6

    fig, axes = plt.subplots(6, 1, figsize=(12, 15), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2, 2, 1.6, 1.4]})
    ax_alt, ax_xy, ax_vz, ax_thr, ax_lat, ax_tl = axes
    _plot_horizontal(ax_xy, f, ts)
    if f.truth:
        ax_alt.plot(ts(f.truth), [-g.position_ned_m[2] for g in f.truth], label="truth", lw=1.6, color="k")
        ax_vz.plot(ts(f.truth), [-g.velocity_ned_m_s[2] for g in f.truth], label="truth", lw=1.4, color="k")
    if f.estimates:
        ax_alt.plot(ts(f.estimates), [-e.z_ned_m for e in f.estimates], label="EKF estimate", lw=1.0,
                    color="tab:blue")
        ax_vz.plot(ts(f.estimates), [-e.vz_ned_m_s for e in f.estimates], label="EKF estimate", lw=0.9,
                   color="tab:blue")
    if f.px4_local:
        ax_alt.plot(ts(f.px4_local), [-m.z_ned_m for m in f.px4_local], label="PX4 EKF2 estimate", lw=0.8,
                    color="tab:purple", alpha=0.8)
    if f.controller:
        tc = ts(f.controller)
        ax_alt.step(tc, [_altitude_setpoint(c) for c in f.controller], where="post", label="setpoint",
                    color="tab:red", ls="--")
        ax_vz.step(tc, [-c.vz_setpoint_ned_m_s for c in f.controller], where="post", label="setpoint",
                   color="tab:red", ls="--", lw=0.9)
        ax_thr.plot(tc, [c.hover_thrust for c in f.controller], label="hover-thrust estimate", color="tab:green")
    if f.setpoints:
        thrust = [s.thrust if s.thrust is not None else -(s.thrust_body or (0, 0, 0))[2] for s in f.setpoints]
        ax_thr.plot(ts(f.setpoints), thrust, label="thrust sent", lw=0.8, color="tab:orange")
    _plot_latency(ax_lat, [r for r in f.loop_latency if r.window.get("total") and r.window["total"].n], ts)
    ax_alt.set_ylabel("altitude (m, up)")
    ax_vz.set_ylabel("vertical speed (m/s, up)")
    ax_thr.set_ylabel("thrust (0..1)")
    for ax in (ax_alt, ax_xy, ax_vz, ax_thr):
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8)

    # Timeline: PX4 mode (top row) and sequencer phase (bottom row).
    colors = plt.get_cmap("tab20")
    palette: dict[str, tuple] = {}
    rows = []
    if f.vehicle:
        rows.append(("PX4 mode", ts(f.vehicle).tolist(),
                     [f"{v.nav_state_name}{' armed' if v.armed else ''}" for v in f.vehicle]))
    if f.controller:
        rows.append(("phase", ts(f.controller).tolist(), [c.phase for c in f.controller]))
    for y, (_name, times, labels) in enumerate(reversed(rows)):
        for a, b, lab in _spans(times, labels):
            c = palette.setdefault(lab, colors(len(palette) % 20))
            ax_tl.barh(y, max(b - a, 0.05), left=a, color=c, edgecolor="white")
            if b - a > 1.5:
                ax_tl.text((a + b) / 2, y, lab, ha="center", va="center", fontsize=7)
    ax_tl.set_yticks(range(len(rows)), [r[0] for r in reversed(rows)])
    ax_tl.set_xlabel("time (s)")
    fig.suptitle(title or "SITL flight")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

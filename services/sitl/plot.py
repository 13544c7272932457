"""The flight plot: altitude (truth, estimate, setpoint), vertical speed, thrust, and the
mode / sequencer phase timeline, on one shared time axis (seconds since the first sample)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from services.sitl.analysis import Flight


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


def plot_flight(f: Flight, path: Path, title: str = "") -> Path:
    starts = [x[0].pub_us for x in (f.truth, f.estimates, f.vehicle, f.controller) if x]
    if not starts:
        raise ValueError("nothing to plot: the recording holds no truth, estimate, status or controller data")
    t0 = min(starts)

    def ts(items) -> np.ndarray:
        return (np.array([m.pub_us for m in items], dtype=float) - t0) / 1e6

    fig, axes = plt.subplots(4, 1, figsize=(12, 11), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2, 1.4]})
    ax_alt, ax_vz, ax_thr, ax_tl = axes
    if f.truth:
        ax_alt.plot(ts(f.truth), [-g.position_ned_m[2] for g in f.truth], label="truth", lw=1.6, color="k")
        ax_vz.plot(ts(f.truth), [-g.velocity_ned_m_s[2] for g in f.truth], label="truth", lw=1.4, color="k")
    if f.estimates:
        ax_alt.plot(ts(f.estimates), [-e.z_ned_m for e in f.estimates], label="EKF estimate", lw=1.0,
                    color="tab:blue")
        ax_vz.plot(ts(f.estimates), [-e.vz_ned_m_s for e in f.estimates], label="EKF estimate", lw=0.9,
                   color="tab:blue")
    if f.controller:
        tc = ts(f.controller)
        ax_alt.step(tc, [-c.z_setpoint_ned_m for c in f.controller], where="post", label="setpoint",
                    color="tab:red", ls="--")
        ax_vz.step(tc, [-c.vz_setpoint_ned_m_s for c in f.controller], where="post", label="setpoint",
                   color="tab:red", ls="--", lw=0.9)
        ax_thr.plot(tc, [c.hover_thrust for c in f.controller], label="hover-thrust estimate", color="tab:green")
    if f.setpoints:
        thrust = [s.thrust if s.thrust is not None else -(s.thrust_body or (0, 0, 0))[2] for s in f.setpoints]
        ax_thr.plot(ts(f.setpoints), thrust, label="thrust sent", lw=0.8, color="tab:orange")
    ax_alt.set_ylabel("altitude (m, up)")
    ax_vz.set_ylabel("vertical speed (m/s, up)")
    ax_thr.set_ylabel("thrust (0..1)")
    for ax in (ax_alt, ax_vz, ax_thr):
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

"""Estimator benchmark: µs per IMU step (seed, default) beside filterpy's ExtendedKalmanFilter
running the same seed model in the same run, equality of the results, and memory over a long
replay; the default model's horizontal channel (services/estimator/horizontal.py) measured as
its cost per step against the default model without it (``horizontal = false``), the baseline
timed in the same run. Prints ONE JSON document.

    python bench/bench_estimator.py               # timing + equality + a 6-minute replay (90k steps)
    python bench/bench_estimator.py --full-hour   # memory over a one-hour replay (900k steps)
    python bench/bench_estimator.py --quick       # smaller everything

An "IMU step" is prediction + accelerometer update + yaw-rate update (``ekf.imu`` on a sample
with no altimeter pending; for the default model also the horizontal channel's step), timed one
call at a time with ``perf_counter_ns``. Inputs are a synthetic flight: a 1 kHz point-mass
multirotor with linear drag, roll/pitch swinging +-10 deg, a slow yaw, climbs and descents,
sampled at 250 Hz with IMU noise and gyro bias, altimeter 50 Hz, GPS (position 0.2 m, velocity
0.07 m/s) every 32nd IMU sample (~8 Hz; fused outside the timed calls).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import random
import statistics
import sys
import time
import tracemalloc

import numpy as np

from harness.estimator_reference import ref_default_step
from schemas.codec import encode
from services.estimator.convert import estimator_state
from services.estimator.ekf import DefaultEkf, make_ekf
from services.estimator.horizontal import HorizontalFilter, ned_from_geodetic
from services.estimator.models import EkfParams, default_params, horizontal_params
from services.sim.sensors import ned_to_geodetic

G = 9.80665
TARGET_MEDIAN_US = 10.0
TARGET_EQUAL = 1e-9
TARGET_TRACEMALLOC_GROWTH_B = 64 * 1024
TARGET_RSS_GROWTH_B = 2 * 1024 * 1024
TARGET_BLOCKS_GROWTH = 500
TARGET_HORIZONTAL_ADDED_US = 5.0  # the horizontal channel's added median cost per IMU step
LAT0, LON0 = 47.397742, 8.545594  # the synthetic flight's GPS origin (PX4 SIH's)


def synthetic_flight(seconds: float, seed: int = 1, c: float = 1.0):
    """[(t_us, ax, ay, az, gx, gy, gz, dt, dt, alt_z or None, gps or None, truth)] at 250 Hz
    (altimeter every 5th; gps = (lat_deg, lon_deg, vn, ve) every 32nd; truth = (x, y, vx, vy))."""
    rng = random.Random(seed)
    gauss = rng.gauss
    bgx, bgy, bgz = gauss(0, 0.003), gauss(0, 0.003), gauss(0, 0.003)
    vx = vy = vz = 0.0
    x = y = 0.0
    z = -2.0
    yaw = 0.0
    out = []
    h = 1e-3
    n = round(seconds * 1000)
    for k in range(n):
        t = k * h
        w1, w2, w3 = 2 * math.pi * 0.2, 2 * math.pi * 0.13, 2 * math.pi * 0.05
        ph = math.radians(10) * math.sin(w1 * t)
        th = math.radians(8) * math.sin(w2 * t + 1.0)
        dph = math.radians(10) * w1 * math.cos(w1 * t)
        dth = math.radians(8) * w2 * math.cos(w2 * t + 1.0)
        dps = 0.2 * math.sin(w3 * t)
        sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
        sps, cps = math.sin(yaw), math.cos(yaw)
        # body FRD -> NED (ZYX)
        r11, r12, r13 = cth * cps, sph * sth * cps - cph * sps, cph * sth * cps + sph * sps
        r21, r22, r23 = cth * sps, sph * sth * sps + cph * cps, cph * sth * sps - sph * cps
        r31, r32, r33 = -sth, sph * cth, cph * cth
        z_sp = -2.0 - 1.5 * (1 - math.cos(2 * math.pi * 0.04 * t))
        thrust = (G + 2.0 * (z - z_sp) + 2.0 * vz) / r33  # per unit mass, along body -z
        ax_n = -r13 * thrust - c * vx
        ay_n = -r23 * thrust - c * vy
        az_n = -r33 * thrust + G - c * vz
        if k % 4 == 3:
            # specific force in body: R^T (a - g e3) = -thrust e3 - c R^T v
            fx = -c * (r11 * vx + r21 * vy + r31 * vz)
            fy = -c * (r12 * vx + r22 * vy + r32 * vz)
            fz = -thrust - c * (r13 * vx + r23 * vy + r33 * vz)
            p = dph - dps * sth
            q = dth * cph + dps * cth * sph
            r = dps * cth * cph - dth * sph
            alt = z + gauss(0, 0.01) if k % 20 == 19 else None
            gps = None
            if k % 128 == 127:
                lat, lon, _ = ned_to_geodetic(LAT0, LON0, 0.0, x + gauss(0, 0.2), y + gauss(0, 0.2), 0.0)
                gps = (lat, lon, vx + gauss(0, 0.07), vy + gauss(0, 0.07))
            out.append(((k + 1) * 1000, fx + gauss(0, 0.05), fy + gauss(0, 0.05), fz + gauss(0, 0.05),
                        p + bgx + gauss(0, 0.004), q + bgy + gauss(0, 0.004), r + bgz + gauss(0, 0.004),
                        0.004, 0.004, alt, gps, (x, y, vx, vy)))
        vx += ax_n * h
        vy += ay_n * h
        vz += az_n * h
        x += vx * h
        y += vy * h
        z += vz * h
        yaw += dps * h
    return out


def pctl(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def feed_gps(e, s) -> None:
    """The sample's GPS fix (if any) to the EKF (velocity) and its horizontal channel (position)."""
    g = s[10]
    if g is None:
        return
    if e.horizontal is not None:
        e.horizontal.gps(s[0], 3, g[0], g[1], g[2], g[3])
    e.gps(s[0], math.nan, g[2], g[3])


def start(model: str, data, params: EkfParams | None = None):
    e = make_ekf(model, params)
    e.heading(0.0)  # the synthetic flight starts heading north (the default model's GPS velocity, x/y)
    for s in data[:50]:
        if s[9] is not None:
            e.altimeter(s[0], s[9])
        feed_gps(e, s)
        e.imu(*s[:9])
    assert e.initialised
    return e


def time_ours(model: str, data, warm: int = 500, params: EkfParams | None = None):
    e = start(model, data, params)
    imu = e.imu
    alt = e.altimeter
    pc = time.perf_counter_ns
    t_imu, t_alt = [], []
    flags_seen: dict[str, int] = {}
    err_p, err_v = [], []
    hz = e.horizontal
    for i, s in enumerate(data[50:], start=50):
        feed_gps(e, s)
        if s[9] is not None:
            alt(s[0], s[9])
            t0 = pc()
            f = imu(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
            dt = pc() - t0
            if i > warm:
                t_alt.append(dt)
        else:
            t0 = pc()
            f = imu(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
            dt = pc() - t0
            if i > warm:
                t_imu.append(dt)
        if f:
            for b in range(16):
                if f & (1 << b):
                    flags_seen[str(1 << b)] = flags_seen.get(str(1 << b), 0) + 1
        if hz is not None and i > 2500 and i % 25 == 0:  # after 10 s: x/y against the flight's truth
            x0, y0 = ned_from_geodetic(LAT0, LON0, *hz.origin)  # the origin (the first fix fused) in truth's frame
            x, y, vx, vy = hz.output()[:4]
            tx, ty, tvx, tvy = s[11]
            err_p.append(math.hypot(x + x0 - tx, y + y0 - ty))
            err_v.append(math.hypot(vx - tvx, vy - tvy))
    pc_overhead = statistics.median([-(pc() - pc()) for _ in range(2000)])
    from services.estimator.models import FLAG_NAMES
    extra = {}
    if hz is not None:
        extra = {"horizontal_pos_err_rms_m": math.sqrt(statistics.fmean(v * v for v in err_p)),
                 "horizontal_vel_err_rms_m_s": math.sqrt(statistics.fmean(v * v for v in err_v)),
                 "horizontal_health": hz.health()}
    return {
        "imu_step_median_us": statistics.median(t_imu) / 1000,
        "imu_step_p99_us": pctl(t_imu, 0.99) / 1000,
        "imu_step_mean_us": statistics.fmean(t_imu) / 1000,
        "with_altimeter_median_us": statistics.median(t_alt) / 1000,
        "timer_overhead_us": pc_overhead / 1000,
        "steps_timed": len(t_imu) + len(t_alt),
        "flags_seen": {FLAG_NAMES[int(k)]: v for k, v in flags_seen.items()},
        **extra,
    }


def time_horizontal_core(data, warm: int = 500):
    """The horizontal core's step alone (``HorizontalFilter.imu``, the call the default EKF makes at
    the end of its step), on the inputs the default EKF gave it in this flight."""
    e = start("default", data)
    hz0 = e.horizontal
    calls = []
    orig = hz0.imu

    def capture(*a):
        calls.append(a)
        orig(*a)

    hz0.imu = capture
    gps_at = {}
    for s in data[50:]:
        if s[10] is not None:
            gps_at[len(calls)] = (s[0], s[10])
        feed_gps(e, s)
        if s[9] is not None:
            e.altimeter(s[0], s[9])
        e.imu(*s[:9])
    hz = HorizontalFilter(horizontal_params(default_params("default")))
    g0 = next(iter(gps_at.values()))
    hz.gps(g0[0], 3, g0[1][0], g0[1][1], g0[1][2], g0[1][3])
    imu = hz.imu
    pc = time.perf_counter_ns
    times = []
    for i, a in enumerate(calls):
        g = gps_at.get(i)
        if g is not None:
            hz.gps(g[0], 3, g[1][0], g[1][1], g[1][2], g[1][3])
        t0 = pc()
        imu(*a)
        dt = pc() - t0
        if i > warm:
            times.append(dt)
    return {"core_imu_median_us": statistics.median(times) / 1000, "core_imu_p99_us": pctl(times, 0.99) / 1000,
            "core_imu_mean_us": statistics.fmean(times) / 1000, "steps_timed": len(times),
            "note": "mean includes the covariance propagation and accelerometer fusion every "
                    "accel_fuse_samples steps (the median step skips them)"}


# --- filterpy running the seed model -----------------------------------------------------------


def filterpy_seed(x0, P0, prm):
    from filterpy.kalman import ExtendedKalmanFilter

    g = prm.gravity_m_s2
    kf = ExtendedKalmanFilter(dim_x=5, dim_z=2, dim_u=3)
    kf.x = np.array(x0, dtype=float).reshape(5, 1)
    kf.P = np.array(P0, dtype=float)
    racc = np.eye(2) * prm.accel_meas_m_s2 ** 2
    rr = np.eye(1) * prm.gyro_z_meas_rad_s ** 2
    ralt = np.eye(1) * prm.alt_meas_m ** 2

    def h_acc(x):
        return np.array([[g * math.sin(x[1, 0])], [-g * math.sin(x[0, 0])]])

    def H_acc(x):
        H = np.zeros((2, 5))
        H[0, 1] = g * math.cos(x[1, 0])
        H[1, 0] = -g * math.cos(x[0, 0])
        return H

    Hr = np.zeros((1, 5))
    Hr[0, 2] = 1.0
    Ha = np.zeros((1, 5))
    Ha[0, 3] = 1.0
    cache: dict = {}

    def step(s):
        ax, ay, az, p, q, r, ad, gd = s[1:9]
        key = (ad, gd)
        if cache.get("key") != key:  # F, B, Q only change with dt
            cache["key"] = key
            F = np.eye(5)
            F[3, 4] = ad
            B = np.zeros((5, 3))
            B[0, 0] = B[1, 1] = gd
            B[4, 2] = ad
            kf.F, kf.B = F, B
            kf.Q = np.diag([prm.gyro_noise_rad_s_rt_hz ** 2 * gd, prm.gyro_noise_rad_s_rt_hz ** 2 * gd,
                            prm.yaw_rate_rw_rad_s2_rt_hz ** 2 * gd, prm.z_noise_m_rt_hz ** 2 * ad,
                            prm.accel_noise_m_s2_rt_hz ** 2 * ad])
        kf.predict(u=np.array([[p], [q], [az + g]]))
        kf.update(np.array([[ax], [ay]]), H_acc, h_acc, R=racc)
        kf.update(np.array([[r]]), lambda x: Hr, lambda x: x[2:3], R=rr)

    def alt(zm):
        kf.update(np.array([[zm]]), lambda x: Ha, lambda x: x[3:4], R=ralt)

    return kf, step, alt


def compare_seed_with_filterpy(data, n_equal: int, n_time: int):
    prm = default_params("seed")
    ours = start("seed", data)
    x0, P0 = ours.state(), ours.covariance_matrix()
    kf, step, alt = filterpy_seed(x0, P0, prm)
    worst_x = worst_p = worst_rel = 0.0
    pc = time.perf_counter_ns
    times = []
    seg = data[50:50 + max(n_equal, n_time)]
    pending = None
    for i, s in enumerate(seg):
        if s[9] is not None:
            ours.altimeter(s[0], s[9])
            pending = s[9]
        ours.imu(*s[:9])
        t0 = pc()
        step(s)
        dt = pc() - t0
        if pending is not None:
            alt(pending)
            pending = None
        elif i > 200:
            times.append(dt)
        if i < n_equal and (i % 50 == 0 or i == n_equal - 1):
            xf = kf.x.ravel()
            Pf = kf.P
            xo = np.array(ours.state())
            Po = np.array(ours.covariance_matrix())
            worst_x = max(worst_x, float(np.max(np.abs(xo - xf))))
            worst_p = max(worst_p, float(np.max(np.abs(Po - Pf))))
            scale = np.maximum(np.abs(Pf), 1e-300)
            worst_rel = max(worst_rel, float(np.max(np.abs(Po - Pf)[np.abs(Pf) > 1e-15] /
                                                    scale[np.abs(Pf) > 1e-15])))
    return {
        "filterpy_imu_step_median_us": statistics.median(times) / 1000,
        "filterpy_imu_step_p99_us": pctl(times, 0.99) / 1000,
        "steps_compared": n_equal,
        "max_abs_state_diff": worst_x,
        "max_abs_cov_diff": worst_p,
        "max_rel_cov_diff": worst_rel,
        "note": "filterpy EKF: predict(u) with F, B, Q; update(accel, H_acc, h_acc); update(gyro z); "
                "update(alt) at 50 Hz; filterpy uses the Joseph form, the seed P = (I - K H) P: equal within rounding",
    }


def compare_default_with_dense(data, n: int):
    # the dense reference has no gates and no altimeter noise adaptation
    prm = default_params("default", gate_chi2_1dof=1e12)
    ours = DefaultEkf(prm)
    e0 = start("default", data)
    x = np.array(e0.state())
    P = np.array(e0.covariance_matrix())
    ours.set_state(x.tolist(), P.tolist(), t_us=data[49][0])
    times = []
    worst_x = worst_p = 0.0
    for i, s in enumerate(data[50:50 + n]):
        alt = s[9]
        if alt is not None:
            ours.altimeter(s[0], alt)
        ours.imu(*s[:9])
        t0 = time.perf_counter_ns()
        x, P = ref_default_step(x, P, s[1:9], prm, alt=alt, alt_lat_s=0.0)
        times.append(time.perf_counter_ns() - t0)
        if i % 50 == 0 or i == n - 1:
            worst_x = max(worst_x, float(np.max(np.abs(np.array(ours.state()) - x))))
            worst_p = max(worst_p, float(np.max(np.abs(np.array(ours.covariance_matrix()) - P))))
    return {"dense_numpy_step_median_us": statistics.median(times) / 1000, "steps_compared": n,
            "max_abs_state_diff": worst_x, "max_abs_cov_diff": worst_p}


# --- memory ------------------------------------------------------------------------------------


def rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def memory_replay(model: str, data, steps: int, trace_steps: int, with_message: bool = True):
    """Replay ``steps`` IMU samples (looping the data with a continuing clock), building and
    encoding the EstimatorState of every step as the service does. Over the whole replay: RSS
    and ``sys.getallocatedblocks()`` (live interpreter blocks; no tracing cost); over the first
    ``trace_steps``: tracemalloc (it traces every float temporary, ~100x slower)."""
    e = start(model, data)
    period_us = data[-1][0] - data[0][0] + 4000
    n = len(data)
    state = {"t_base": 0, "k": 0}

    def run(count: int) -> None:
        for _ in range(count):
            k = state["k"]
            i = 50 + k % (n - 50)
            if i == 50 and k:
                state["t_base"] += period_us
            s = data[i]
            t = s[0] + state["t_base"]
            if s[10] is not None and e.horizontal is not None:
                g = s[10]
                e.horizontal.gps(t, 3, g[0], g[1], g[2], g[3])
            if s[9] is not None:
                e.altimeter(t, s[9])
            e.imu(t, s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8])
            if with_message:
                encode(estimator_state(e, t))
            state["k"] = k + 1

    warm = min(5_000, trace_steps // 4)
    run(warm)
    # tracemalloc over a sub-replay
    gc.collect()
    tracemalloc.start()
    run(1000)
    gc.collect()
    tm0 = tracemalloc.get_traced_memory()[0]
    run(max(0, trace_steps - 1000))
    gc.collect()
    tm1, tm_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # the long replay, untraced
    gc.collect()
    blocks0, rss0 = sys.getallocatedblocks(), rss_bytes()
    t0 = time.perf_counter()
    rest = max(0, steps - state["k"])
    samples = []
    chunk = max(1, rest // 10)
    while rest > 0:
        m = min(chunk, rest)
        run(m)
        rest -= m
        gc.collect()
        samples.append((state["k"], sys.getallocatedblocks(), rss_bytes()))
    wall = time.perf_counter() - t0
    blocks1, rss1 = samples[-1][1:] if samples else (blocks0, rss0)
    return {
        "steps": state["k"], "replayed_s": state["k"] / 250.0, "untraced_wall_s": wall,
        "with_message_encode": with_message,
        "tracemalloc_steps": trace_steps, "tracemalloc_growth_b": tm1 - tm0, "tracemalloc_peak_b": tm_peak,
        "allocated_blocks_start": blocks0, "allocated_blocks_end": blocks1,
        "allocated_blocks_growth": blocks1 - blocks0,
        "rss_start_b": rss0, "rss_end_b": rss1, "rss_growth_b": rss1 - rss0,
        "trend": [{"step": k, "blocks": b, "rss_b": r} for k, b, r in samples],
        "imu_steps_counted": e.imu_steps, "initialised": e.initialised,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer steps everywhere")
    ap.add_argument("--full-hour", action="store_true", help="memory over 900k steps (250 Hz x 3600 s)")
    ap.add_argument("--memory-steps", type=int, help="memory replay length in IMU steps")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    quick = a.quick
    t_wall = time.perf_counter()
    data = synthetic_flight(30.0 if quick else 120.0, seed=a.seed)
    mem_steps = a.memory_steps or (900_000 if a.full_hour else 20_000 if quick else 90_000)
    res: dict = {"bench": "estimator", "python": platform.python_version(), "machine": platform.machine(),
                 "cpus": os.cpu_count(), "inputs": f"synthetic flight, {len(data)} IMU samples at 250 Hz"}
    res["seed_model"] = time_ours("seed", data)
    res["default_model"] = time_ours("default", data)
    res["default_model_without_horizontal"] = time_ours("default", data,
                                                        params=default_params("default", horizontal=False))
    d_on, d_off = res["default_model"], res["default_model_without_horizontal"]
    res["horizontal_channel"] = {
        "added_median_us": d_on["imu_step_median_us"] - d_off["imu_step_median_us"],
        "added_mean_us": d_on["imu_step_mean_us"] - d_off["imu_step_mean_us"],
        **time_horizontal_core(data),
        "baseline": "default_model_without_horizontal (horizontal = false), timed in this run",
    }
    res["filterpy_seed"] = compare_seed_with_filterpy(data, n_equal=2000 if quick else 5000,
                                                      n_time=2000 if quick else 5000)
    res["default_vs_dense_numpy"] = compare_default_with_dense(data, n=300 if quick else 1000)
    trace_steps = 2_000 if quick else 10_000
    res["memory"] = {m: memory_replay(m, data, mem_steps, trace_steps) for m in ("seed", "default")}
    fp = res["filterpy_seed"]
    res["speedup_seed_vs_filterpy"] = fp["filterpy_imu_step_median_us"] / res["seed_model"]["imu_step_median_us"]
    res["speedup_default_vs_filterpy_seed"] = (fp["filterpy_imu_step_median_us"]
                                               / res["default_model"]["imu_step_median_us"])
    dn = res["default_vs_dense_numpy"]
    targets = {
        "seed_imu_step_median_le_10us": res["seed_model"]["imu_step_median_us"] <= TARGET_MEDIAN_US,
        "default_imu_step_median_le_10us": res["default_model"]["imu_step_median_us"] <= TARGET_MEDIAN_US,
        "horizontal_added_median_le_5us": res["horizontal_channel"]["added_median_us"] <= TARGET_HORIZONTAL_ADDED_US,
        "seed_equals_filterpy_1e-9": max(fp["max_abs_state_diff"], fp["max_abs_cov_diff"]) <= TARGET_EQUAL,
        "default_equals_dense_reference_1e-9": max(dn["max_abs_state_diff"], dn["max_abs_cov_diff"]) <= TARGET_EQUAL,
        "memory_flat_tracemalloc_le_64KiB": all(v["tracemalloc_growth_b"] <= TARGET_TRACEMALLOC_GROWTH_B
                                               for v in res["memory"].values()),
        "memory_flat_rss_le_2MiB": all(v["rss_growth_b"] <= TARGET_RSS_GROWTH_B for v in res["memory"].values()),
        "memory_flat_allocated_blocks_le_500": all(v["allocated_blocks_growth"] <= TARGET_BLOCKS_GROWTH
                                                   for v in res["memory"].values()),
    }
    res["memory_replay_note"] = (f"{mem_steps} steps = {mem_steps / 250 / 60:.1f} min of 250 Hz data"
                                 + ("" if mem_steps >= 900_000 else "; --full-hour for the 900k-step hour"))
    res["targets"] = targets
    res["pass"] = all(targets.values())
    res["wall_s"] = time.perf_counter() - t_wall
    print(json.dumps(res, indent=2))
    return 0 if res["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())

"""The estimator as a real process on a real Zenoh mesh: sim data in (IMU, barometer or PX4's local
z, and for the default model GPS, PX4's attitude and status and the commanded thrust), estimates
out, garbage counted while good data still flows; a bad configuration exits 2 naming the setting."""

from __future__ import annotations

import itertools
import math
import time

import msgspec
import pytest

from harness.processes import Collector, ServiceProcess, client, free_port_base, stack_env, wait_until
from schemas import keys
from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    GpsSample,
    GroundTruth,
    ImuSample,
    LocalPosition,
    Px4Attitude,
    VehicleStatus,
)

TOPIC_OF = {ImuSample: keys.IMU, LocalPosition: keys.LOCAL_POSITION, BaroAltitude: keys.BARO, GpsSample: keys.GPS,
            Px4Attitude: keys.ATTITUDE, VehicleStatus: keys.VEHICLE_STATUS, AttitudeSetpoint: keys.ATTITUDE_SETPOINT}


def sim_messages(seconds: float = 8.0, seed: int = 2):
    """A short recorded sim flight: armed, climbing off the ground with a small roll; with PX4's
    attitude, status and GPS, and the commanded thrust (as the controller publishes it, answering
    the sim's current sample)."""
    from services.sim.batch import BatchSim

    sim = BatchSim(seed=seed, boot_arming_delay_s=0.3,
                   outputs={"imu", "local_position", "baro", "gps", "truth", "attitude", "status"})
    msgs = sim.run_for(0.5)
    sim.set_attitude_target((1.0, 0.0, 0.0, 0.0), thrust=0.0)
    sim.command("set_mode", mode="OFFBOARD")
    sim.command("arm")
    q = (math.cos(math.radians(3) / 2), math.sin(math.radians(3) / 2), 0.0, 0.0)
    while sim.time_s < seconds:
        sim.set_attitude_target(q, thrust=0.55)
        msgs.append(AttitudeSetpoint(t_us=sim.time_us, q_wxyz=q, thrust=0.55, sample_t_us=sim.time_us))
        msgs += sim.step(10)
    return msgs


def publish(c, msgs, pace_s: float = 0.0005, on=tuple(TOPIC_OF)):
    pubs = {t: c.publisher(TOPIC_OF[t]) for t in on}
    n = 0
    for m in msgs:
        if type(m) in on:
            if type(m) is ImuSample:
                # received now, as the bridge stamps it: the sim's own rx_us would make every
                # sample after a pause in this replay look like a backlog (and be withheld)
                m = msgspec.structs.replace(m, rx_us=time.time_ns() // 1000)
            pubs[type(m)].put(m)
            if type(m) is ImuSample:
                n += 1
                time.sleep(pace_s)
    return n


def start_estimator(base, *args):
    proc = ServiceProcess.module("services.estimator", *args, env=stack_env(base))
    return proc


def connected(c, proc):
    wait_until(lambda: "estimator" in c.alive_services() or not proc.alive(), 30.0, "estimator liveliness")
    assert proc.alive(), proc.output()
    time.sleep(1.0)  # let its subscriptions reach this session


@pytest.mark.timeout(150)
def test_service_estimates_from_imu_and_baro_and_counts_garbage():
    msgs = sim_messages()
    imu_t = {m.t_us for m in msgs if isinstance(m, ImuSample)}
    truth = {m.t_us: m for m in msgs if isinstance(m, GroundTruth)}
    base = free_port_base()
    with start_estimator(base) as proc, client(base) as c:
        got = Collector()
        cov = Collector()
        status = Collector()
        c.subscribe(keys.ESTIMATOR_STATE, got)
        c.subscribe(keys.ESTIMATOR_COVARIANCE, cov)
        c.subscribe(keys.SERVICE_STATUS, status, key=keys.health_key("1", "estimator"))
        connected(c, proc)
        half = len(msgs) // 2
        n1 = publish(c, msgs[:half])
        wait_until(lambda: any(e.health.initialised for e in got.snapshot()), 30.0, "an initialised estimate")

        # garbage on the IMU key (undecodable), and a decodable sample with NaN: both counted
        c.session.put(keys.IMU.key("1"), b"\xc1 definitely not msgpack")
        bad = ImuSample(t_us=max(imu_t) + 10**9, accel_m_s2=(math.nan, 0.0, -9.8), gyro_rad_s=(0.0, 0.0, 0.0),
                        accel_dt_s=0.004, gyro_dt_s=0.004)
        c.publisher(keys.IMU).put(bad)
        before = len(got)
        n2 = publish(c, msgs[half:])  # good data still flows after the garbage
        wait_until(lambda: len(got) > before + 0.5 * n2, 30.0, "estimates after the garbage")

        n_gps = sum(isinstance(m, GpsSample) for m in msgs)
        n_sp = sum(isinstance(m, AttitudeSetpoint) for m in msgs)

        def rejected():  # the health key is 1 Hz and its counters a 0.2 s copy: wait for one that has it all
            s = status.snapshot()
            return (s and s[-1].rejected.get(keys.IMU.key("1"), 0) >= 2 and s[-1].counters.get("published", 0) > 0
                    and s[-1].counters.get("imu_rejected", 0) >= 1
                    and s[-1].counters.get("gps_received", 0) >= 0.5 * n_gps
                    and s[-1].counters.get("setpoints_received", 0) >= 0.5 * n_sp)

        wait_until(rejected, 20.0, "the garbage and the NaN sample counted in the estimator's health")
        st = status.snapshot()[-1]
        assert st.service == "estimator"
        assert st.counters["imu_rejected"] >= 1  # the NaN one (the undecodable one never reaches the filter)
        # the default model's extra inputs reached it
        assert 0.5 * n_gps <= st.counters["gps_received"] <= n_gps
        assert 0.5 * n_sp <= st.counters["setpoints_received"] <= n_sp

        est = got.snapshot()
        assert len(est) >= 0.5 * (n1 + n2)
        assert all(e.t_us in imu_t for e in est)  # stamped with the IMU sample it used
        assert all(e.t_us != bad.t_us for e in est)
        assert [e.t_us for e in est] == sorted(e.t_us for e in est)
        last = est[-1]
        assert last.model == "default" and last.health.initialised and last.health.healthy
        assert last.health.alt_updates > 0 and last.health.alt_source == "baro"  # the default altimeter
        assert last.health.rejected_imu["non_finite"] == 1
        assert len(last.state) == len(last.state_names) == 15
        # the covariance on its own key, at 10 Hz of IMU time, each at an estimate's instant; the
        # estimate itself stays lean
        assert all(not e.covariance for e in est)
        covs = cov.snapshot()
        assert covs and all(len(m.covariance) == 225 and m.state_names == last.state_names for m in covs)
        assert all(math.isfinite(v) for v in covs[-1].covariance)
        assert {m.t_us for m in covs} <= {e.t_us for e in est}
        gaps = [b.t_us - a.t_us for a, b in itertools.pairwise(covs)]
        assert gaps and min(gaps) >= 100_000 and len(covs) >= 0.5 * (max(imu_t) - min(imu_t)) / 100_000
        # the loop's trace: each estimate names when its IMU sample was published (by this client)
        assert all(0 < e.imu_pub_us <= e.pub_us for e in est)
        assert set(last.innovations) == {"accel_x", "accel_y", "gyro_z", "alt"}
        # and the estimates are right: against the sim's truth at the same instants
        errs = [(abs(e.roll_rad - truth[e.t_us].roll_rad), abs(e.z_ned_m - truth[e.t_us].position_ned_m[2]))
                for e in est if e.t_us in truth and e.health.initialised]
        assert errs
        # the sim has SIH's IMU noise (gyro 0.1 rad/s, accel up to 1.2 m/s^2 per sample) and this
        # flight accelerates sideways at 3 deg of roll all along (measured: 0.64 deg RMS; a whole
        # mission's hover is held to 0.6 deg in the flight tests)
        late = errs[len(errs) // 2:]
        assert math.degrees(math.sqrt(sum(a * a for a, _ in late) / len(late))) < 1.0
        assert max(math.degrees(a) for a, _ in late) < 2.5
        assert math.sqrt(sum(b * b for _, b in late) / len(late)) < 0.05 and max(b for _, b in late) < 0.15
        assert proc.stop() == 0


@pytest.mark.timeout(150)
def test_service_seed_model_on_local_position():
    """The seed model on PX4's local z (the other altimeter); it takes none of the default model's
    extra inputs (it does not subscribe to them: published anyway, they change nothing)."""
    msgs = sim_messages(seconds=2.5, seed=3)
    base = free_port_base()
    with start_estimator(base, "--model", "seed", "--altimeter", "local_position") as proc, client(base) as c:
        got = Collector()
        cov = Collector()
        status = Collector()
        c.subscribe(keys.ESTIMATOR_STATE, got)
        c.subscribe(keys.ESTIMATOR_COVARIANCE, cov)
        c.subscribe(keys.SERVICE_STATUS, status, key=keys.health_key("1", "estimator"))
        connected(c, proc)
        publish(c, msgs)
        wait_until(lambda: any(e.health.alt_updates > 20 for e in got.snapshot()), 30.0, "local-z-fused estimates")
        wait_until(lambda: status.snapshot() and status.snapshot()[-1].counters.get("alt_received", 0) > 20, 10.0,
                   "the counters in the estimator's health")
        last = got.snapshot()[-1]
        assert last.model == "seed" and len(last.state) == 5
        wait_until(lambda: cov.snapshot(), 5.0, "a covariance")
        assert len(cov.snapshot()[-1].covariance) == 25
        assert last.health.alt_source == "local_position"
        counters = status.snapshot()[-1].counters
        assert counters["gps_received"] == 0 and counters["setpoints_received"] == 0
        assert proc.stop() == 0


def test_bad_configuration_exits_with_a_clear_error():
    base = free_port_base()
    proc = start_estimator(base, "--param", "accel_meas_m_s2=-1")
    assert proc.proc.wait(30) == 2
    assert "accel_meas_m_s2" in proc.output()

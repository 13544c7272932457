"""The default model's new parts: the vertical channel's thrust model (``VerticalFilter``, chosen
per IMU step, learning k_T), the ground lock and the learnt altimeter offset, altimeter origin
steps, coasting through IMU gaps, GPS velocity into the attitude block, and the seed model
ignoring the default model's extra inputs. Pure: the filter and a small vertical plant, no I/O.

The plant is independent of the filter: a level multirotor on a vertical line (z down, the ground
at z = 0), its collective thrust command delayed and lagged by the motors, times a thrust gain,
along body -z, linear drag, the ground holding it up; integrated at 1 kHz, the IMU reporting the
mean specific force over its 4 ms interval, the altimeter z plus its own origin.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from services.estimator import models as M
from services.estimator.ekf import DefaultEkf, SeedEkf, make_ekf
from services.estimator.models import default_params
from services.estimator.vertical import BA, BB, BG, KT, VZ, VerticalFilter, VerticalParams

G = 9.80665


DT = 0.004


SZ, SVZ, SKT, SBALT = 3, 4, 12, 13  # DefaultEkf state indices


STATUS_EVERY = 50  # PX4's status at 5 Hz (the bridge's SYS_STATUS / EXTENDED_SYS_STATE rate)


class Plant:
    def __init__(self, kt: float, tau_s: float = 0.05, delay_s: float = 0.015, drag_1_s: float = 1.0, seed: int = 1,
                 accel_sigma: float = 1.0, alt_sigma: float = 0.065, alt_origin: float = 0.0,
                 soft_ground: bool = False):
        self.kt, self.tau, self.delay, self.c = kt, tau_s, delay_s, drag_1_s
        self.z = self.vz = self.lag = 0.0
        self.t_us = 0
        self.cmds: list[tuple[int, float]] = [(0, 0.0)]
        self.r = random.Random(seed)
        self.accel_sigma, self.alt_sigma = accel_sigma, alt_sigma
        self.alt_origin = alt_origin  # the altimeter reads z + alt_origin
        self.on_ground = True
        self.k = 0
        self.soft_ground = soft_ground  # the ground zeroes the speed without an impulse (PX4 SIH)

    def command(self, thrust: float) -> None:
        """The controller's command, in effect (before the motors' delay and lag) from now."""
        self.cmds.append((self.t_us, thrust))

    def _cmd_at(self, t_us: float) -> float:
        for tc, th in reversed(self.cmds):
            if tc <= t_us:
                return th
        return 0.0

    def advance(self) -> float:
        """One IMU interval (4 ms at 1 kHz); returns the mean body z specific force over it."""
        f_sum = 0.0
        for _ in range(4):
            self.t_us += 1000
            self.lag += 1e-3 / self.tau * (self._cmd_at(self.t_us - self.delay * 1e6) - self.lag)
            acc = G - self.kt * self.lag - self.c * self.vz  # free flight, down positive
            n = 0.0  # the ground's normal force per unit mass, up: holds it, stops a descent at up to 3 g
            if self.z >= 0.0 and self.soft_ground:
                self.z, self.vz, n = 0.0, 0.0, max(acc, 0.0)
            elif self.z >= 0.0:
                n = max(0.0, min(acc + self.vz / 1e-3, max(acc, 0.0) + 3 * G))
            self.vz += (acc - n) * 1e-3
            self.z += self.vz * 1e-3
            self.on_ground = n > 0.0
            f_sum += -self.kt * self.lag - self.c * self.vz - n
        return f_sum / 4

    def feed(self, e, imu: bool = True, alt_every: int = 5) -> int | None:
        """Advance one IMU interval and give the filter the altimeter (every alt_every-th) and IMU sample."""
        f = self.last_f = self.advance()
        self.k += 1
        if self.k % alt_every == 0:
            e.altimeter(self.t_us, self.z + self.alt_origin + self.r.gauss(0, self.alt_sigma))
        if not imu:
            return None
        g = self.r.gauss
        return e.imu(self.t_us, g(0, 0.05), g(0, 0.05), f + g(0, self.accel_sigma), g(0, 0.003), g(0, 0.003),
                     g(0, 0.003), DT, DT)


def on_the_ground(e):
    """PX4 says: disarmed, on the ground, before any arming (the default model holds z = 0)."""
    e.vehicle_state(False, True)
    return e


def pd_thrust(pl: Plant, z_sp: float, hover: float) -> float:
    return min(max(hover * (1.0 + 1.5 * (pl.z - z_sp) + 1.2 * pl.vz), 0.0), 1.0)


def thrust_params(**kw):
    """The default model with its thrust model's constants set here (the plant's lag and delay)."""
    base = {"thrust_model": True, "thrust_gain_init_m_s2": 19.6, "thrust_tau_s": 0.05, "thrust_delay_s": 0.015,
            "drag_coeff_1_s": 1.0}
    base.update(kw)
    return default_params("default", **base)


def take_off(e, pl: Plant, hover: float, z_sp: float = -2.0, seconds: float = 10.0, t_arm: float = 2.0,
             spool_s: float = 1.5, rows: list | None = None, status_every: int = STATUS_EVERY):
    """Disarmed on the ground, armed at t_arm, the command spooling up over spool_s (as PX4 does),
    then a PD on the plant's height to z_sp. PX4's status at 5 Hz. Appends (t, z, vz, true z,
    true vz, mode) to rows."""
    e.vehicle_state(False, True)
    n0 = pl.k
    for k in range(round(seconds / DT)):
        t = k * DT
        if k == round(t_arm / DT):
            e.vehicle_state(True, True)  # arming is a status change: published at once
        elif (n0 + k) % status_every == 0:
            e.vehicle_state(t >= t_arm, pl.on_ground)
        if t < t_arm:
            cmd = 0.0
        elif t < t_arm + spool_s:
            cmd = hover * (t - t_arm) / spool_s
        else:
            cmd = pd_thrust(pl, z_sp, hover)
        pl.command(cmd)
        e.thrust(pl.t_us, cmd)
        pl.feed(e)
        if rows is not None and e.initialised:
            x = e.state()
            rows.append((pl.t_us * 1e-6, x[SZ], x[SVZ], pl.z, pl.vz, e.vert.mode))


def hold(e, pl: Plant, z_sp: float, hover: float, seconds: float, rows: list | None = None, imu: bool = True,
         thrust: bool = True):
    for _ in range(round(seconds / DT)):
        if pl.k % STATUS_EVERY == 0:
            e.vehicle_state(True, pl.on_ground)
        cmd = pd_thrust(pl, z_sp, hover)
        pl.command(cmd)
        if thrust:
            e.thrust(pl.t_us, cmd)
        pl.feed(e, imu=imu)
        if rows is not None and imu:
            x = e.state()
            rows.append((pl.t_us * 1e-6, x[SZ], x[SVZ], pl.z, pl.vz, e.vert.mode))


def rms(v):
    return math.sqrt(float(np.mean(np.square(v))))


def hovering_in_thrust_mode(seed=2, **plant_kw):
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    pl = Plant(kt, seed=seed, **plant_kw)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-1.0, seconds=8.0)
    assert e.vert.mode == "thrust" and not e.vert.ground_lock
    return e, pl, hover


def level_steps(e, t, n, thrust=None):
    """n level IMU steps at rest (specific force -g), optionally commanding ``thrust``."""
    for _ in range(n):
        t += 4000
        if thrust is not None:
            e.thrust(t - 4000, thrust)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    return t


def tilted_hover_filter(roll_rad: float):
    """A VerticalFilter in thrust mode hovering at a roll angle: thrust on body z only, so the
    specific force is -k_T T and its vertical component balances g."""
    vp = VerticalParams()
    v = VerticalFilter(vp)
    v.ground_lock = False
    sph, cph = math.sin(roll_rad), math.cos(roll_rad)
    thrust = vp.gravity_m_s2 / (vp.thrust_gain_init_m_s2 * cph)
    t = 0
    for _ in range(500):
        t += 4000
        v.add_thrust(t, thrust)
        v.predict(t, DT, 0.0, 0.0, -vp.thrust_gain_init_m_s2 * thrust, sph, cph, 0.0, 1.0, 0.0, 0.0, False)
    assert v.mode == "thrust"
    return v


def test_thrust_model_is_chosen_and_learns_the_thrust_gain():
    """Consistent data (the plant is the thrust model, its gain 18.5 where the filter starts at
    19.6): after the take-off the thrust model carries the vertical channel, learns k_T, and its vz
    and z are markedly better than the accelerometer-driven twin's on the same data."""
    kt_true = 18.5
    results = {}
    for model_on in (True, False):
        e = make_ekf("default", thrust_params(thrust_model=model_on))
        pl = Plant(kt_true, seed=1, alt_origin=-0.4)
        hover = G / kt_true
        rows: list = []
        take_off(e, pl, hover, z_sp=-2.0, seconds=8.0, rows=rows)
        hold(e, pl, -4.0, hover, 8.0, rows)  # climb 2 m and hover
        hold(e, pl, -1.0, hover, 8.0, rows)  # descend 3 m and hover
        air = [r for r in rows if r[0] > 6.0]
        results[model_on] = (e, rms([r[2] - r[4] for r in air]), rms([r[1] - r[3] for r in air]),
                             sum(r[5] == "thrust" for r in air) / len(air))
    e, vz_rms, z_rms, frac = results[True]
    assert not e.vert.ground_lock
    assert frac > 0.9
    assert e.state()[SKT] == pytest.approx(kt_true, abs=0.1)
    assert math.sqrt(e.covariance_matrix()[SKT][SKT]) < 0.1  # and knows it
    assert vz_rms < 0.02 and z_rms < 0.03
    e_acc, vz_rms_acc, z_rms_acc, frac_acc = results[False]
    assert frac_acc == 0.0 and e_acc.state()[SKT] == e_acc.params.thrust_gain_init_m_s2  # k_T untouched
    # the model's gain is in the vertical speed (its accelerometer noise no longer integrates);
    # the height, pinned by the altimeter either way, is still better
    assert vz_rms < 0.5 * vz_rms_acc and z_rms < 0.8 * z_rms_acc


def test_a_thrust_gain_learnt_wrong_is_relearnt_from_the_accelerometer():
    """k_T is learnt only while the model is in use, and a k_T far enough off puts every residual
    out of the gate (the model is never used again: in a CI run a take-off transient over a 50 ms
    link taught it 24 where PX4 SIH has 20, and the hover was flown on the accelerometer, twice as
    rough). Hovering on our commands with the residual out of the gate for thrust_relearn_s, the
    steady k_T the accelerometer implies replaces it, and the model is back."""
    e, pl, hover = hovering_in_thrust_mode(accel_sigma=0.5)
    e.vert.x[KT] = 24.0  # as if a transient had taught it
    rows: list = []
    hold(e, pl, -1.0, hover, 8.0, rows)
    assert rows[50][5] == "accel"  # out of the gate at once
    assert e.vert.thrust_gain_relearns == 1
    assert e.state()[SKT] == pytest.approx(pl.kt, abs=0.3)
    assert all(r[5] == "thrust" for r in rows if r[0] > rows[0][0] + 4.0)  # the model is back for good
    assert e.health()["thrust_gain_relearns"] == 1


def test_the_thrust_gain_is_not_relearnt_from_commands_that_do_not_drive_the_vehicle():
    """PX4 flying the vehicle by itself (a failsafe) while our commands still arrive: the gain they
    imply wanders with them, so it is never taken."""
    e, pl, hover = hovering_in_thrust_mode(accel_sigma=0.5)
    rows: list = []
    for k in range(round(8.0 / DT)):
        if pl.k % STATUS_EVERY == 0:
            e.vehicle_state(True, pl.on_ground)
        pl.command(pd_thrust(pl, -1.0, hover))  # what drives the vehicle ...
        e.thrust(pl.t_us, 0.3 + 0.4 * (k * DT / 8.0))  # ... and what we command: not the same
        pl.feed(e)
        rows.append(e.vert.mode)
    assert e.vert.thrust_gain_relearns == 0
    assert e.state()[SKT] == pytest.approx(pl.kt, abs=0.5)  # untouched (learnt before, not since)


def test_touchdown_falls_back_to_accel_mode_at_once():
    """Descending on a low command (the vehicle accelerates down at ~1.5 m/s^2, drag bounding it) it
    touches the ground (stopped within a few cm: not clipping the accelerometer), then the specific
    force is -g while the command stays low, so the thrust model (which says 'falling') no longer
    explains the accelerometer. The filter must leave the thrust model at once (entering it takes
    thrust_settle_s of agreement; leaving takes none) and keep the vehicle on the ground; staying in
    the model would run vz away at ~1.5 m/s^2."""
    e, pl, hover = hovering_in_thrust_mode(accel_sigma=0.3)
    low = 0.85 * hover
    rows: list = []
    t_contact = None
    f_max = 0.0
    for _ in range(round(3.0 / DT)):
        if pl.k % STATUS_EVERY == 0:
            e.vehicle_state(True, False)  # PX4's land detector has not noticed yet
        pl.command(low)
        e.thrust(pl.t_us, low)
        pl.feed(e)
        f_max = max(f_max, abs(pl.last_f))
        if t_contact is None and pl.on_ground:
            t_contact = pl.t_us
        x = e.state()
        rows.append((pl.t_us, x[SZ], x[SVZ], pl.z, pl.vz, e.vert.mode))
    assert t_contact is not None and f_max < 0.5 * e.params.accel_range_m_s2  # far from clipping
    before = [r for r in rows if r[0] < t_contact - 100_000]
    assert sum(r[5] == "thrust" for r in before) > 0.9 * len(before)  # the descent was in thrust mode
    t_accel = next(r[0] for r in rows if r[0] >= t_contact and r[5] == "accel")
    # within the residual's low-pass time constant (entering the model takes thrust_settle_s more)
    assert (t_accel - t_contact) * 1e-6 < e.vparams.thrust_residual_tau_s
    on_ground = [r for r in rows if r[0] >= t_contact]
    assert all(r[5] == "accel" for r in on_ground if r[0] > t_accel)  # and stays out
    assert max(abs(r[2]) for r in on_ground if r[0] > t_contact + 300_000) < 0.1
    assert max(abs(r[1]) for r in on_ground if r[0] > t_contact + 300_000) < 0.1


def descend_onto_the_ground(e, pl: Plant, hover: float, sense, after_contact_s: float, vz_sp: float = 0.3):
    """The controller's cascade (its gains: 0.3 thrust per m/s, 0.2 per m) holding a steady vz_sp
    descent on the estimated speed, until after_contact_s past the plant's contact; PX4's status
    says armed, not landed (its land detector has not noticed: the thrust is not low).
    ``sense(e, pl)`` advances the plant one IMU interval and gives the filter what reaches it.
    Returns (rows of (t_us, z, vz, true z, command, mode), the contact's t_us)."""
    integral = 0.0
    rows: list = []
    t_contact = None
    for _ in range(round(30.0 / DT)):
        if pl.k % STATUS_EVERY == 0:
            e.vehicle_state(True, False)
        vz_err = e.state()[SVZ] - vz_sp
        integral += vz_err * DT
        cmd = min(max(hover + 0.3 * vz_err + 0.2 * integral, 0.0), 1.0)
        pl.command(cmd)
        e.thrust(pl.t_us, cmd)
        sense(e, pl)
        if t_contact is None and pl.on_ground:
            t_contact = pl.t_us
        x = e.state()
        rows.append((pl.t_us, x[SZ], x[SVZ], pl.z, cmd, e.vert.mode))
        if t_contact is not None and pl.t_us > t_contact + after_contact_s * 1e6:
            break
    assert t_contact is not None, "the plant never reached the ground"
    return rows, t_contact


def lossy_link(seed: int, hides_the_stop):
    """``sense`` for descend_onto_the_ground: 20 % of the barometer (10 Hz) and IMU samples lost,
    and the IMU sample ``hides_the_stop((on_ground, vz) before it, pl)`` says carries the stop."""
    lossy = random.Random(seed)

    def sense(e, pl: Plant) -> None:
        before = (pl.on_ground, pl.vz)
        f = pl.advance()
        pl.k += 1
        if pl.k % 25 == 0 and lossy.random() > 0.2:
            e.altimeter(pl.t_us, pl.z + pl.r.gauss(0, 0.065))
        if not hides_the_stop(before, pl) and lossy.random() > 0.2:
            g = pl.r.gauss
            e.imu(pl.t_us, g(0, 0.05), g(0, 0.05), f + g(0, 0.3), g(0, 0.003), g(0, 0.003), g(0, 0.003), DT, DT)
    return sense


# seed 1: a noise spike gates the altimeter first; the gate's own drift judge (1.5 s of gated
# samples: a constant is an origin step, a drift a speed error) then finds it
@pytest.mark.parametrize(("seed", "found_within_s", "sank_m"),
                         [(0, 2.0, 0.3), (1, 3.5, 1.0), (2, 2.0, 0.3), (3, 2.0, 0.3)])
def test_a_touchdown_without_an_impulse_is_found_by_the_altimeter_within_two_seconds(seed, found_within_s,
                                                                                     sank_m):
    """As PX4 SIH lands: the ground zeroes the speed of a steady 0.3 m/s descent with no impulse, so
    at the descent's command the accelerometer reads exactly what the thrust model expects (zero
    acceleration) and the altimeter alone knows. Fused (not gated), it held the height ~0.2 m
    (3 sigma) behind the model's drift: in a flight the estimate sank through the ground at 0.3 m/s
    for 10 s, the controller never saw the touchdown and held hover thrust, and the vehicle tipped
    on the ground. The innovation's one-sided mean is the speed error: found within 2 s, the
    estimate never more than 0.3 m below the ground, then the cascade takes the thrust down."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    pl = Plant(kt, seed=seed, accel_sigma=0.3, soft_ground=True)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-2.0, seconds=8.0)
    assert e.vert.mode == "thrust"
    b0 = e.state()[SBALT]
    vz_sp = 0.3
    rows, t_contact = descend_onto_the_ground(e, pl, hover, lambda e, pl: pl.feed(e, alt_every=25), 6.0, vz_sp)
    before = [r for r in rows if t_contact - 2_000_000 < r[0] < t_contact]
    assert all(r[5] == "thrust" for r in before)
    assert sum(r[2] for r in before) / len(before) == pytest.approx(vz_sp, abs=0.03)
    assert any(r[5] == "thrust" for r in rows if r[0] > t_contact + 200_000)  # the stop was not seen at once
    assert e.vert.speed_errors >= 1
    t_found = next(r[0] for r in rows if r[0] > t_contact and r[5] == "accel")
    assert (t_found - t_contact) * 1e-6 < found_within_s  # before: 10 s in a flight, 3.4 s here
    assert max(r[1] for r in rows) < sank_m  # never far below the ground
    late = [r for r in rows if r[0] > t_contact + 4_000_000]  # on the accelerometer alone again:
    assert max(abs(r[1]) for r in late) < 0.15 and max(abs(r[2]) for r in late) < 0.15  # its noise
    assert max(r[4] for r in late) < hover - 0.05  # the thrust taken down: a touchdown the controller sees
    assert abs(e.state()[SBALT] - b0) < 0.1  # not taken as the altimeter's origin moving


@pytest.mark.parametrize("seed", [0, 1, 3])  # seeds whose contact the filter misses at first
def test_a_touchdown_the_accelerometer_never_shows_is_found_by_the_altimeter(seed):
    """A steady 0.3 m/s descent in thrust mode, the controller's cascade (its gains: 0.3 thrust per
    m/s, 0.2 per m) holding the estimated speed, over a lossy link (20 % of the IMU and barometer
    samples lost, the barometer at 10 Hz as PX4's). It meets the ground, and the IMU sample that
    carries the stop is among the lost (PX4 SIH zeroes the speed without an impulse at all). On the
    ground at the steady-descent command the accelerometer reads what the model expects of the
    descent (zero acceleration both ways): only the altimeter knows. Its innovation then drifts,
    which an origin step (a constant) does not, so once gated it must reopen the height and speed
    and leave the model, not move the altimeter's offset. (It did move the offset: in a CI run the
    estimate sank 1.5 m below the ground at 0.3 m/s for two minutes and the landing never ended.)
    Then the cascade, seeing the vehicle still, takes the thrust down, as the touchdown detector
    needs."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    pl = Plant(kt, seed=seed, accel_sigma=0.3)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-3.0, seconds=8.0)
    assert e.vert.mode == "thrust"
    b0 = e.state()[SBALT]
    vz_sp = 0.3
    # the IMU sample that carries the stop is lost
    sense = lossy_link(seed, lambda before, pl: pl.on_ground and not before[0])
    rows, t_contact = descend_onto_the_ground(e, pl, hover, sense, 12.0, vz_sp)
    before = [r for r in rows if t_contact - 2_000_000 < r[0] < t_contact]
    assert all(r[5] == "thrust" for r in before)  # descending in thrust mode ...
    assert sum(r[2] for r in before) / len(before) == pytest.approx(vz_sp, abs=0.03)  # ... steadily
    # the accelerometer missed the stop (the filter stayed in, or went back to, the thrust model on
    # the ground): the altimeter's drift must be read as a speed error ... It showed it (the plant's
    # ground stops the vehicle at up to 3 g, over 2-3 IMU samples of which only the first is lost,
    # so whether the rest are lost depends on the trajectory; the filter left the model at once and
    # stayed out): there is no speed error in thrust mode to find
    in_model_on_ground = any(r[5] == "thrust" for r in rows if r[0] > t_contact + 100_000)
    assert e.vert.speed_errors == (1 if in_model_on_ground else 0)
    assert abs(e.state()[SBALT] - b0) < 0.1  # ... not as the altimeter's origin moving
    late = [r for r in rows if r[0] > t_contact + 10_000_000]
    assert max(abs(r[1]) for r in late) < 0.15  # on the ground
    assert max(abs(r[2]) for r in late) < 0.1  # and still
    assert max(r[4] for r in late) < hover - 0.05  # the cascade took the thrust down (a touchdown shows)
    assert max(r[1] for r in rows) < 1.2  # the estimate never sank far below the ground


@pytest.mark.parametrize("condition", ["stale_command", "below_thrust_min", "clipped", "at_rest", "disabled"])
def test_thrust_model_is_not_used_when_its_conditions_fail(condition):
    """Consistent hover in thrust mode, then one of the documented conditions fails: the next IMU
    step is in accel mode (a stale command: once thrust_stale_s has passed)."""
    kt = 19.6
    prm = thrust_params(thrust_gain_init_m_s2=kt, thrust_model=condition != "disabled")
    e = DefaultEkf(prm)
    e.vehicle_state(True, False)
    vp = e.vparams
    thrust = 0.5
    t = 0
    e.altimeter(1, -1.0)

    def step(thrust_cmd, clip=0, command=True):
        nonlocal t
        t += 4000
        if command:
            e.thrust(t - 4000, thrust_cmd)
        if (t // 4000) % 5 == 0:
            e.altimeter(t, -1.0)
        return e.imu(t, 0.0, 0.0, -kt * e.vert.thrust_lag if e.vert.thrust_lag > 0.1 else -G, 0.0, 0.0, 0.0, DT, DT,
                     accel_clip=clip)

    for _ in range(250):
        step(thrust)
    if condition == "disabled":
        assert e.vert.mode == "accel"
        return
    assert e.vert.mode == "thrust"
    if condition == "stale_command":
        n = 0
        while e.vert.mode == "thrust":
            step(thrust, command=False)
            n += 1
        assert n * DT == pytest.approx(vp.thrust_stale_s + vp.thrust_delay_s, abs=2 * DT)
    elif condition == "below_thrust_min":
        # the lagged thrust below thrust_min_model (the specific force follows: no residual)
        while e.vert.thrust_lag >= vp.thrust_min_model:
            assert e.vert.mode == "thrust"
            step(0.5 * vp.thrust_min_model)
        step(0.5 * vp.thrust_min_model)
        assert e.vert.mode == "accel"
    elif condition == "clipped":
        step(thrust, clip=1)
        assert e.vert.mode == "accel"
    else:
        e.vehicle_state(False, True)
        step(thrust)
        assert e.vert.mode == "accel" and e.vert.at_rest


def test_thrust_commands_out_of_order_are_dropped_and_a_restarted_clock_clears_them():
    """Commands are kept in PX4 time order: one older than the newest by less than 1 s is out of
    order (dropped); one more than 1 s older is PX4's restarted clock (a reboot): the old commands
    are forgotten and it is taken. reset() forgets the commands and the lagged thrust."""
    vp = VerticalParams()
    v = VerticalFilter(vp)

    def lag_after_step(t_us):
        v.predict(t_us, DT, 0.0, 0.0, -G, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, False)
        return v.thrust_lag

    a = min(DT / vp.thrust_tau_s, 1.0)
    v.add_thrust(10_000_000, 0.5)
    v.add_thrust(9_500_000, 0.9)  # 0.5 s older: out of order
    assert lag_after_step(10_100_000) == pytest.approx(a * 0.5, rel=1e-12)
    v.add_thrust(200_000, 0.8)  # 9.8 s older: the clock restarted
    lag0 = v.thrust_lag
    assert lag_after_step(300_000) == pytest.approx(lag0 + a * (0.8 - lag0), rel=1e-12)
    lag1 = v.thrust_lag
    assert lag_after_step(10_104_000) == lag1  # the old clock's 0.5 forgotten (the 0.8 is stale there)
    v.reset(0.0)
    assert v.thrust_lag == 0.0
    assert lag_after_step(304_000) == 0.0  # no command any more


def test_ground_lock_learns_the_altimeter_offset_through_a_boot_calibration_step():
    """On the ground before the first take-off the height is pinned to 0: the altimeter's reading
    (its origin is arbitrary: -0.4 m here) is its offset, and when PX4 re-calibrates the barometer
    (its origin steps by 0.8 m, no reset counter) the offset takes the step, not the height. After
    the take-off the height above the take-off ground is right, whatever the altimeter's origin."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt))
    pl = Plant(kt, seed=4, alt_origin=-0.4)
    e.vehicle_state(False, True)
    hover = G / kt
    rows = []
    for k in range(round(12.0 / DT)):
        if k == round(4.0 / DT):
            pl.alt_origin = -0.4 + 0.8  # PX4's boot-time barometer calibration
        if k % STATUS_EVERY == 0:
            e.vehicle_state(False, True)
        pl.feed(e)
        if e.initialised:
            x = e.state()
            rows.append((k * DT, x[SZ], x[SVZ], x[SBALT]))
    assert e.vert.ground_lock and e.vert.at_rest
    assert rows[0][3] == pytest.approx(-0.4, abs=0.2)  # the first reading
    assert max(abs(r[1]) for r in rows) < 0.01 and max(abs(r[2]) for r in rows) < 0.02
    assert np.mean([r[3] for r in rows if 2.0 < r[0] < 4.0]) == pytest.approx(-0.4, abs=0.03)
    assert np.mean([r[3] for r in rows if r[0] > 7.0]) == pytest.approx(0.4, abs=0.03)
    # fly: the lock ends, the height is the plant's, the altimeter's origin no error
    rows2: list = []
    take_off(e, pl, hover, z_sp=-1.5, seconds=10.0, t_arm=0.5, rows=rows2)
    assert not e.vert.ground_lock
    assert rms([r[1] - r[3] for r in rows2 if r[0] > pl.t_us * 1e-6 - 4.0]) < 0.05
    assert e.state()[SZ] == pytest.approx(-1.5, abs=0.1)


@pytest.mark.parametrize("in_flight", [False, True])
def test_an_announced_recalibration_whose_step_shows_a_sample_later_is_re_referenced(in_flight):
    """PX4 broadcasts its new barometer calibration (the bridge bumps the altimeter's reset counter)
    a sample or two before pressure_alt shows the step: the first sample with the new counter still
    reads the old origin, the next ones the new. Within alt_reset_window_s a disagreement beyond the
    gate re-references again, so the height never takes the step, on the ground or in flight."""
    if in_flight:
        e, pl, hover = hovering_in_thrust_mode(seed=6)
    else:
        kt = 19.6
        e = on_the_ground(make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt)))
        pl, hover = Plant(kt, seed=6), None
        for _ in range(round(3.0 / DT)):
            pl.feed(e)
    z_before = e.state()[SZ]
    counter = 0
    zs = []
    for k in range(round(3.0 / DT)):
        if hover is not None:
            pl.command(pd_thrust(pl, -1.0, hover))
        if k == 10:
            counter = 1  # the announcement: this and later samples carry the new counter ...
        if k == 15:
            pl.alt_origin += 0.5  # ... the step shows one altimeter sample later
        f = pl.advance()
        pl.k += 1
        if pl.k % 5 == 0:
            e.altimeter(pl.t_us, pl.z + pl.alt_origin + pl.r.gauss(0, pl.alt_sigma), counter)
        e.imu(pl.t_us, 0.0, 0.0, f + pl.r.gauss(0, pl.accel_sigma), 0.0, 0.0, 0.0, DT, DT)
        zs.append(e.state()[SZ] - pl.z)
    assert e.health()["alt_resets"] == 1
    assert max(abs(d) for d in zs) < 0.1, max(zs, key=abs)  # the 0.5 m step never became height
    assert abs(e.state()[SZ] - (pl.z if in_flight else 0.0)) < 0.05 and abs(z_before - e.state()[SZ]) < 0.1


def test_ground_lock_is_set_by_px4_saying_disarmed_on_the_ground_before_any_arming():
    """The hold starts only when PX4 says disarmed and on the ground and this filter has never heard
    of the vehicle armed; at rest only while disarmed and PX4 says on the ground."""
    v = make_ekf("default").vert
    assert not v.ground_lock and not v.at_rest  # a fresh filter: no status, no hold
    cases = {
        # statuses in order -> (ground_lock, at_rest) after the last one
        ((False, None),): (False, False),  # PX4 does not say it is on the ground: neither
        ((False, False),): (False, False),
        ((False, True),): (True, True),
        ((False, True), (False, None)): (True, False),  # held, but no longer known to be at rest
        ((False, True), (True, True)): (True, False),  # armed on the ground: held until the take-off
        ((False, True), (True, True), (False, True)): (True, True),  # disarmed again before any take-off
        ((False, True), (False, False)): (True, False),  # disarmed "in the air": not armed, still held
        ((True, True), (False, True)): (False, True),  # first heard of armed: never held
        ((True, False), (False, True)): (False, True),  # started in flight, landed and disarmed
        ((False, True), (True, False), (False, True)): (False, True),  # flown: never held again
    }
    for statuses, expect in cases.items():
        e = make_ekf("default")
        for armed, on_ground in statuses:
            e.vehicle_state(armed, on_ground)
        assert (e.vert.ground_lock, e.vert.at_rest) == expect, statuses


def test_ground_lock_ends_when_armed_and_flying_or_spinning_up():
    """Released on the IMU step where, armed, the lagged thrust reaches thrust_min_model (no status
    needed), or when PX4 says armed and in the air; never by thrust while disarmed."""
    vp = VerticalParams()
    prm = default_params("default")
    e = on_the_ground(make_ekf("default", prm))
    e.altimeter(1, -1.0)
    t = level_steps(e, 0, 50)
    v = e.vert
    assert v.ground_lock and v.at_rest and e.state()[SZ] == 0.0
    # disarmed, the controller commanding thrust (e.g. before arming): still held
    t = level_steps(e, t, 100, thrust=vp.thrust_min_model + 0.05)
    assert v.thrust_lag >= vp.thrust_min_model and v.ground_lock
    t = level_steps(e, t, 100, thrust=0.1)  # the command back to idle, still disarmed
    # armed, the motors at idle: held
    e.vehicle_state(True, True)
    t = level_steps(e, t, 100, thrust=0.1)
    assert v.ground_lock and not v.at_rest and v.thrust_lag < vp.thrust_min_model
    # spinning up: released on the very IMU step the lagged thrust reaches thrust_min_model
    while v.ground_lock:
        lag0 = v.thrust_lag
        t = level_steps(e, t, 1, thrust=vp.thrust_min_model + 0.05)
        assert (v.thrust_lag >= vp.thrust_min_model) != v.ground_lock
    assert lag0 < vp.thrust_min_model <= v.thrust_lag
    e.vehicle_state(True, True)  # PX4 still says on the ground: stays released
    assert not v.ground_lock
    e.vehicle_state(False, True)  # landed and disarmed: at rest, never held again
    assert v.at_rest and not v.ground_lock
    # PX4 says armed and in the air: released without any thrust command
    e2 = on_the_ground(make_ekf("default", prm))
    e2.vehicle_state(True, True)
    assert e2.vert.ground_lock
    e2.vehicle_state(True, False)
    assert not e2.vert.ground_lock


@pytest.mark.parametrize(("held", "armed", "rw"), [
    (False, False, "flight"), (True, False, "ground"), (True, True, "flight"), (False, True, "flight")])
@pytest.mark.parametrize("coast", [False, True])
def test_altimeter_offset_random_walk_is_the_grounds_only_while_held_and_disarmed(held, armed, rw, coast):
    """b_alt may follow PX4's boot-time barometer calibration (alt_offset_rw_ground_m_rt_hz) only
    while held on the take-off ground and disarmed; armed (motors spinning, the take-off coming) or
    not held it drifts like the barometer in flight. Over an IMU step and over coasted lost time
    alike. P diagonal, so the ground pseudo-measurements do not touch b_alt's variance."""
    vp = VerticalParams()
    assert vp.alt_offset_rw_ground_m_rt_hz > 10 * vp.alt_offset_rw_m_rt_hz
    v = VerticalFilter(vp)
    v.ground_lock, v.armed = held, armed
    p0 = v.P[BB][BB]
    T = 0.3 if coast else DT
    if coast:
        v.coast(T)
    else:
        v.predict(4000, DT, 0.0, 0.0, -G, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, False)
    q = vp.alt_offset_rw_ground_m_rt_hz if rw == "ground" else vp.alt_offset_rw_m_rt_hz
    assert v.P[BB][BB] - p0 == pytest.approx(q * q * T, rel=1e-9)


@pytest.mark.parametrize("thrust_model", [True, False])
def test_a_take_off_before_the_next_status_is_not_a_height_error(thrust_model):
    """PX4's status arrives at 1 Hz between changes: armed (published at once), then the
    controller takes off at once (no spool-up). The release condition (armed, lagged thrust >=
    thrust_min_model) holds within ~0.1 s and is checked on every IMU step, so z is not pinned to
    0 while the vehicle climbs before the next status (which would put the climb into
    alt_offset_m for good). The commanded thrust reaches the filter whether or not its thrust model
    is used (the service subscribes to the setpoints either way)."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt, thrust_model=thrust_model))
    pl = Plant(kt, seed=3, accel_sigma=0.3, alt_sigma=0.02)
    rows: list = []
    take_off(e, pl, G / kt, z_sp=-2.0, seconds=12.0, t_arm=3.0, spool_s=0.0, status_every=250, rows=rows)
    assert pl.z == pytest.approx(-2.0, abs=0.02)
    assert max(abs(r[1] - r[3]) for r in rows) < 0.15  # never pinned while climbing
    assert e.state()[SZ] == pytest.approx(pl.z, abs=0.05)
    assert e.vert.alt_jumps == 0


def test_estimator_started_in_flight_before_the_first_status_gets_the_height():
    """The estimator (re)starts while the vehicle hovers 5 m up (PX4 and the barometer have run since
    the take-off, so the barometer reads -5 m); the first VehicleStatus (armed, in air) comes 0.2 s
    after the first IMU sample, i.e. after the filter initialised (25 samples). Without a status
    it is not held, and a first status saying armed never holds it: z is the barometer's -5 m."""
    e = make_ekf("default")
    t = 0
    for k in range(1250):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -5.0)
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        if k == 50:
            e.vehicle_state(True, False)
        if k == 100:
            e.vehicle_state(False, True)  # and a later "disarmed on the ground" (it landed) does not either
    assert not e.vert.ground_lock
    assert e.state()[SZ] == pytest.approx(-5.0, abs=0.1)


@pytest.mark.parametrize("thrust_model", [True, False])
def test_altimeter_step_in_flight(thrust_model):
    """Hovering, the altimeter's origin steps by +1 m (no reset counter). In thrust mode the model and
    the accelerometer agree that the vehicle did not move: after alt_jump_s gated, alt_offset_m takes
    the step and the height never moves. In accel mode a drifted estimate is the likelier
    explanation: z and vz are reopened and follow the altimeter (the height is then 1 m off: the
    price of not having the model)."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt, thrust_model=thrust_model))
    pl = Plant(kt, seed=5, accel_sigma=0.5)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-1.0, seconds=8.0)
    assert e.vert.mode == ("thrust" if thrust_model else "accel")
    b0 = e.state()[SBALT]
    pl.alt_origin += 1.0
    rows: list = []
    hold(e, pl, -1.0, hover, 6.0, rows)
    assert e.vert.alt_jumps == 1
    if thrust_model:
        assert all(r[5] == "thrust" for r in rows)
        assert max(abs(r[1] - r[3]) for r in rows) < 0.1  # the height never took the step
        assert e.state()[SBALT] == pytest.approx(b0 + 1.0, abs=0.05)
    else:
        assert e.state()[SZ] - pl.z == pytest.approx(1.0, abs=0.1)
        assert e.state()[SBALT] == pytest.approx(b0, abs=0.05)
    assert e.alt_updates > 0 and e.health()["healthy"]


@pytest.mark.parametrize("thrust_model", [True, False])
def test_coasting_through_a_half_second_imu_gap(thrust_model):
    """0.5 s of IMU samples lost (the altimeter too; the commands still flow) while the vehicle
    accelerates upwards (its command stepped up 0.3 s before). The sample after the gap carries the
    gap as its dt (the bridge's). In thrust mode the model carries the vehicle through (the lagged
    thrust and k_T predict the acceleration): small errors and a small vz uncertainty; the
    accelerometer-driven twin coasts with an unknown acceleration and is off by about the
    acceleration times the gap."""
    kt = 19.6
    e = make_ekf("default", thrust_params(thrust_gain_init_m_s2=kt, thrust_model=thrust_model))
    pl = Plant(kt, seed=6, accel_sigma=0.5)
    hover = G / kt
    take_off(e, pl, hover, z_sp=-1.0, seconds=8.0)
    step_cmd = 1.1 * hover
    for _ in range(round(0.3 / DT)):
        pl.command(step_cmd)
        e.thrust(pl.t_us, step_cmd)
        pl.feed(e)
    assert e.vert.mode == ("thrust" if thrust_model else "accel")
    vz0 = pl.vz
    for _ in range(round(0.5 / DT)):  # lost: nothing reaches the filter but the commands
        pl.command(step_cmd)
        e.thrust(pl.t_us, step_cmd)
        pl.advance()
        pl.k += 1
    assert pl.vz - vz0 < -0.3  # the vehicle did accelerate meanwhile
    f = pl.advance()
    flags = e.imu(pl.t_us + 0, 0.0, 0.0, f, 0.0, 0.0, 0.0, 0.504, 0.504)
    assert flags & M.GAP and not flags & M.DT_INVALID and e.initialised
    x, P = e.state(), e.covariance_matrix()
    z_err, vz_err = x[SZ] - pl.z, x[SVZ] - pl.vz
    if thrust_model:
        assert abs(z_err) < 0.05 and abs(vz_err) < 0.1
        assert math.sqrt(P[SVZ][SVZ]) < 0.5 * e.params.gap_accel_sigma_m_s2 * 0.5
    else:
        assert abs(vz_err) > 0.3  # the lost acceleration
        assert math.sqrt(P[SVZ][SVZ]) >= e.params.gap_accel_sigma_m_s2 * 0.5  # and it knows
    # and it goes on
    rows: list = []
    hold(e, pl, -1.0, hover, 3.0, rows)
    assert abs(rows[-1][1] - rows[-1][3]) < 0.1 and abs(rows[-1][2] - rows[-1][4]) < 0.05


def test_coast_in_thrust_mode_level_keeps_the_hover():
    v = tilted_hover_filter(0.0)
    vz0 = v.x[VZ]
    v.coast(0.5)
    assert v.x[VZ] == pytest.approx(vz0, abs=0.01)


def test_coast_in_thrust_mode_tilted_keeps_the_hover():
    """Hovering at 20 deg roll (vz = 0, the model balanced: cos(roll) k_T T = g): coasting over 0.5 s
    must keep vz ~0 (without predict()'s cos(roll) cos(pitch) the model's thrust would be 6 % too
    strong, ~0.6 m/s^2 up)."""
    v = tilted_hover_filter(math.radians(20.0))
    vz0 = v.x[VZ]
    v.coast(0.5)
    assert v.x[VZ] == pytest.approx(vz0, abs=0.01)


@pytest.mark.parametrize("mode", ["accel", "thrust"])
def test_coast_grows_the_random_walks_over_the_lost_time(mode):
    """predict() adds z_noise^2 dt, accel_bias_rw^2 dt, alt_offset_rw^2 dt, gps_offset_rw^2 dt and
    (thrust mode) thrust_gain_rw^2 dt to those variances on every step; coasting over T must add
    them times T (z: on top of its motion and the unknown acceleration of the gap)."""
    vp = VerticalParams()
    v = tilted_hover_filter(0.0) if mode == "thrust" else VerticalFilter(vp)
    assert v.mode == mode and not v.ground_lock
    P0 = [row[:] for row in v.P]
    T = 0.5
    v.coast(T)
    for i, rw in ((BA, vp.accel_bias_rw_m_s3_rt_hz), (BB, vp.alt_offset_rw_m_rt_hz), (BG, vp.gps_offset_rw_m_rt_hz),
                  (KT, vp.thrust_gain_rw_m_s3_rt_hz if mode == "thrust" else 0.0)):
        assert v.P[i][i] == pytest.approx(P0[i][i] + rw * rw * T, rel=1e-9), i
    sa = vp.gap_model_sigma_m_s2 if mode == "thrust" else vp.gap_accel_sigma_m_s2
    pzz = (P0[0][0] + 2 * T * P0[0][VZ] + T * T * P0[VZ][VZ] + sa * sa * T ** 4 / 4
           + vp.z_noise_m_rt_hz ** 2 * T)
    assert v.P[0][0] == pytest.approx(pzz, rel=1e-9)


def test_coast_in_accel_mode_is_an_unknown_acceleration():
    vp = VerticalParams()
    v = VerticalFilter(vp)
    v.ground_lock = False
    v.x[VZ] = -1.0
    P0 = [row[:] for row in v.P]
    z0 = v.x[0]
    T = 0.2
    v.coast(T)
    assert v.mode == "accel"
    assert v.x[0] == pytest.approx(z0 - 1.0 * T) and v.x[VZ] == -1.0
    assert v.P[VZ][VZ] >= P0[VZ][VZ] + (vp.gap_accel_sigma_m_s2 * T) ** 2
    assert v.P[KT][KT] == P0[KT][KT]  # no thrust model: k_T untouched


def test_gps_velocity_removes_the_roll_error_of_an_accelerometer_y_bias():
    """At rest, level, with a 0.3 m/s^2 accelerometer y bias: from the accelerometer alone a tilt and
    a bias look the same (the drag model's steady state f_y = -g roll + b_ay), so the initial roll
    error (-b_ay / g, ~1.75 deg) stays. GPS says the vehicle does not move (v = 0): then the body
    velocity cannot be what a roll would build up, so the roll goes to the truth and the bias
    state takes the 0.3."""
    b_ay = 0.3
    out = {}
    for with_gps in (False, True):
        e = make_ekf("default", default_params("default", accel_meas_m_s2=0.1, accel_meas_y_m_s2=0.1))
        e.vehicle_state(False, True)
        r = random.Random(7)
        t = 0
        for k in range(round(40.0 / DT)):
            t += 4000
            if k % 5 == 0:
                e.altimeter(t, r.gauss(0.0, 0.02))
            e.imu(t, r.gauss(0, 0.05), b_ay + r.gauss(0, 0.05), -G + r.gauss(0, 0.05), r.gauss(0, 0.003),
                  r.gauss(0, 0.003), r.gauss(0, 0.003), DT, DT)
            if with_gps and k % 25 == 0 and e.initialised:
                e.heading(1.0)
                e.gps(t, 480.0 + r.gauss(0, 0.3), 0.0 + r.gauss(0, 0.03), 0.0 + r.gauss(0, 0.03))
        out[with_gps] = e
    roll_no_gps = math.degrees(out[False].state()[0])
    roll_gps = math.degrees(out[True].state()[0])
    assert roll_no_gps < -0.75 * math.degrees(b_ay / G)  # the accelerometer alone: most of the error stays
    assert abs(roll_gps) < 0.2
    assert out[True].state()[11] == pytest.approx(b_ay, abs=0.05)  # accel_bias_y took it
    assert out[True].gps_vel_updates > 100 and out[True].gps_vel_gated == 0
    assert out[False].gps_vel_updates == 0


def test_gps_altitude_offset_is_learnt_and_gates_outliers():
    e = on_the_ground(make_ekf("default"))
    e.altimeter(1, -1.0)
    t = 0
    r = random.Random(3)
    for k in range(round(10.0 / DT)):
        t += 4000
        if k % 5 == 0:
            e.altimeter(t, -1.0 + r.gauss(0, 0.02))
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
        if k % 25 == 0 and e.initialised:
            assert e.gps(t, 489.4 + r.gauss(0, 0.3), math.nan, math.nan) & M.ALT_FUSED  # no velocity: altitude only
    x = e.state()
    assert x[14] == pytest.approx(-489.4, abs=0.2)  # -alt_msl = z + b_gps, z = 0 on the ground
    assert abs(x[SZ]) < 0.01 and e.gps_vel_updates == 0
    n = e.vert.gps_gated
    assert not e.gps(t + 1, 489.4 + 50.0, math.nan, math.nan) & M.ALT_FUSED  # 50 m off: gated
    assert e.vert.gps_gated == n + 1 and e.state()[14] == x[14]
    assert make_ekf("default").gps(1, 489.4, 0.0, 0.0) == M.NOT_INITIALISED


def test_heading_is_px4s_on_the_ground_then_integrated_from_the_body_rates():
    """PX4's heading (EKF2's yaw) is taken while on the take-off ground; in flight (where PX4 SIH's
    EKF2 yaw wanders) it is ignored and the heading follows the body rates."""
    e = on_the_ground(make_ekf("default"))
    e.altimeter(1, -1.0)
    t = 0
    for _ in range(50):
        t += 4000
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    assert e.heading_rad is None
    e.heading(0.3)
    e.heading(0.4)
    assert e.heading_rad == 0.4
    e.vehicle_state(True, False)  # flying
    e.heading(1.5)
    assert e.heading_rad == 0.4
    for _ in range(500):  # level, yawing at 0.5 rad/s for 2 s
        t += 4000
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.5, DT, DT)
    assert e.heading_rad == pytest.approx(0.4 + 1.0, abs=1e-3)
    e.heading(float("nan"))
    assert e.heading_rad == pytest.approx(1.4, abs=1e-3)


def test_gps_velocity_needs_a_heading():
    e = make_ekf("default")
    e.altimeter(1, -1.0)
    t = 0
    for _ in range(50):
        t += 4000
        e.imu(t, 0.0, 0.0, -G, 0.0, 0.0, 0.0, DT, DT)
    e.heading(float("nan"))  # ignored
    e.gps(t, 480.0, 1.0, 0.0)
    assert e.gps_vel_updates == 0
    e.heading(0.0)
    u0 = e.state()[8]
    e.gps(t + 1, 480.0, 0.5, 0.0)  # 0.5 m/s north, heading north: body x velocity
    assert e.gps_vel_updates == 1 and e.gps_vel_gated == 0 and e.state()[8] > u0 + 0.1


def test_seed_model_ignores_the_new_inputs():
    a, b = SeedEkf(), SeedEkf()
    r = random.Random(2)
    t = 0
    for k in range(500):
        t += 4000
        sample = (r.gauss(0, 0.1), r.gauss(0, 0.1), -G + r.gauss(0, 0.1), r.gauss(0, 0.01), r.gauss(0, 0.01),
                  r.gauss(0, 0.01), DT, DT)
        alt = -1.0 + r.gauss(0, 0.02)
        for e in (a, b):
            if k % 5 == 0:
                e.altimeter(t, alt)
        b.thrust(t, 0.6)
        b.heading(0.5)
        b.vehicle_state(k > 100, k < 300)
        assert b.gps(t, 480.0 + k, 3.0, -2.0) == M.OK
        assert a.imu(t, *sample) == b.imu(t, *sample)
    assert a.initialised and b.initialised
    assert a.state() == b.state() and a.covariance() == b.covariance()
    assert a.health() == b.health()
    assert len(b.state()) == len(M.SEED_STATES) == 5




"""The sim without sockets or clocks: plant + emulated PX4, stepped as fast as Python goes.

It emits the project's schemas exactly as the bridge would publish them from PX4's MAVLink
streams, all stamped with the sim boot clock (``t_us``, the clock of HIGHRES_IMU.time_usec)::

    from services.sim.batch import BatchSim
    sim = BatchSim(seed=1, boot_arming_delay_s=0.5)
    sim.run_for(1.0)
    sim.set_attitude_target((1, 0, 0, 0), thrust=0.0)   # the offboard signal ...
    sim.command("set_mode", mode="OFFBOARD")            # -> (0, [])
    sim.command("arm")                                  # -> (0, ["Armed by external command"])
    for _ in range(100):                                # 1 s at 100 Hz setpoints
        sim.set_attitude_target((1, 0, 0, 0), thrust=0.75)
        msgs = sim.step(10)                             # ImuSample, LocalPosition, ...

Commands follow the same commander rules as over MAVLink (they are the same code:
``services.sim.autopilot``). ``pub_us`` of the emitted messages is set to ``t_us`` (no wall
clock here); ``seq`` counts per message type from 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from schemas.messages import (
    AttitudeSetpoint,
    BaroAltitude,
    CommandAck,
    GpsSample,
    GroundTruth,
    ImuSample,
    LinkStats,
    LocalPosition,
    Message,
    PositionSetpoint,
    Px4Attitude,
    StatusText,
    VehicleCommandRequest,
    VehicleCommandResult,
    VehicleStatus,
)
from services.px4 import mavlink as mav
from services.px4 import modes as pm
from services.px4.mavlink import LANDED_STATE_NAMES, RESULT_NAMES, SEVERITY_NAMES
from services.sim.core import SimCore
from services.sim.dynamics import Wind
from services.sim.params import SimParams

TRUTH_HZ = 100.0
ESTIMATE_HZ = 50.0  # LocalPosition, BaroAltitude, Px4Attitude
STATUS_HZ = 5.0

ALL_OUTPUTS = frozenset({"imu", "local_position", "baro", "gps", "attitude", "status", "statustext", "command_ack",
                         "truth"})


def _make_wind(wind, seed: int) -> Wind | None:
    if wind is None or isinstance(wind, Wind):
        return wind
    if isinstance(wind, dict):
        return Wind(wind.get("mean_ned_m_s", (0.0, 0.0, 0.0)), wind.get("gust_std_m_s", 0.0),
                    wind.get("gust_tau_s", 2.0), seed=seed)
    return Wind(tuple(wind), seed=seed)


class BatchSim:
    """One vehicle, socket-free. See the module docstring."""

    def __init__(self, params: SimParams | None = None, seed: int = 0, noise: float = 1.0,
                 imu_hz: float = 250.0, physics_hz: float = 1000.0, boot_arming_delay_s: float | None = None,
                 wind=None, outputs: Iterable[str] | None = None, sysid: int = 1) -> None:
        p = params or SimParams()
        over: dict = {}
        if params is None or imu_hz != 250.0:
            over["imu_hz"] = float(imu_hz)
        if params is None or physics_hz != 1000.0:
            over["physics_hz"] = float(physics_hz)
        if boot_arming_delay_s is not None:
            over["boot_arming_delay_s"] = float(boot_arming_delay_s)
        if over:
            p = p.replace(**over)
        self.params = p
        self.seed = seed
        self.core = SimCore(p, seed=seed, noise=noise, wind=_make_wind(wind, seed))
        self.outputs = frozenset(ALL_OUTPUTS if outputs is None else outputs)
        unknown = self.outputs - ALL_OUTPUTS
        if unknown:
            raise ValueError(f"unknown outputs {sorted(unknown)}; known: {sorted(ALL_OUTPUTS)}")
        self.core.collect = bool(self.outputs & {"imu", "baro", "gps"})
        self.sysid = sysid
        hz = p.physics_hz
        self._truth_div = max(1, round(hz / TRUTH_HZ))
        self._est_div = max(1, round(hz / ESTIMATE_HZ))
        self._status_div = max(1, round(hz / STATUS_HZ))
        self._chunk = math.gcd(self._truth_div, math.gcd(self._est_div, self._status_div))
        self._seq: dict[type, int] = {}
        self._acks: list[tuple[int, int, int]] = []
        self._text_cursor = 0
        self._status_key: tuple | None = None
        self._baro_ref: float | None = None
        self.last_param_value: float | None = None

    # --- state --------------------------------------------------------------------------

    @property
    def time_us(self) -> int:
        return self.core.t_us

    @property
    def time_s(self) -> float:
        return self.core.t_us / 1e6

    @property
    def armed(self) -> bool:
        return self.core.ap.armed

    @property
    def nav_state(self) -> int:
        return self.core.ap.nav_state

    @property
    def nav_state_name(self) -> str:
        return self.core.ap.nav_state_name

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES[self.core.ap.landed_state]

    @property
    def failsafe(self) -> bool:
        return self.core.ap.failsafe

    @property
    def plant(self):
        return self.core.plant

    @property
    def autopilot(self):
        return self.core.ap

    @property
    def truth(self) -> GroundTruth:
        return self._truth_msg(self.core.t_us)

    # --- inputs -------------------------------------------------------------------------

    def command(self, name: str, **kw) -> tuple[int, list[str]]:
        """"arm" / "disarm" (force=False: the magic 21196; PX4 still runs the arming checks for an
        external command, so it only matters for disarming in the air), "set_mode" (mode=...,
        any name ``services.px4.modes.resolve_mode`` knows), "land", "return", "takeoff",
        "set_param" (param_name, param_value), "get_param" (param_name) -> (MAV_RESULT, texts).
        For get_param the value is in ``self.last_param_value``."""
        ap = self.core.ap
        t = self.core.t_us
        n0 = len(ap.texts)
        force = bool(kw.get("force", False))
        if name in ("arm", "disarm"):
            # external, as over MAVLink: arming runs PX4's checks even when forced
            cmd = mav.MAV_CMD_COMPONENT_ARM_DISARM
            results = ap.command(t, cmd, 1.0 if name == "arm" else 0.0, mav.ARM_FORCE_MAGIC if force else 0.0)
        elif name == "set_mode":
            req = pm.resolve_mode(kw.get("mode"))
            if req is None:
                raise ValueError(f"unknown mode {kw.get('mode')!r}; known: {', '.join(pm.SET_MODE_NAMES)}")
            cmd = mav.MAV_CMD_DO_SET_MODE
            results = ap.command(t, cmd, float(pm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(req.main_mode),
                                 float(req.sub_mode))
        elif name == "land":
            cmd = mav.MAV_CMD_NAV_LAND
            results = ap.command(t, cmd)
        elif name in ("return", "rtl"):
            cmd = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
            results = ap.command(t, cmd)
        elif name == "takeoff":
            cmd = mav.MAV_CMD_NAV_TAKEOFF
            results = ap.command(t, cmd)
        elif name == "set_param":
            v = kw.get("param_value")
            ok = ap.set_param(str(kw.get("param_name")), float("nan") if v is None else float(v))
            self.last_param_value = ap.params.get(str(kw.get("param_name")))
            return (mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_FAILED), []
        elif name == "get_param":
            self.last_param_value = ap.params.get(str(kw.get("param_name")))
            return (mav.MAV_RESULT_ACCEPTED if self.last_param_value is not None else mav.MAV_RESULT_FAILED), []
        else:
            raise ValueError(f"unknown command {name!r}")
        for r in results:
            self._acks.append((t, cmd, r))
        return results[-1], [txt for _t, _s, txt in ap.texts[n0:]]

    def set_attitude_target(self, q_wxyz, thrust: float | None = None, thrust_body=None,
                            body_rates_frd_rad_s=None) -> bool:
        """As if SET_ATTITUDE_TARGET arrived now (refreshes the offboard signal)."""
        mask = 0
        if thrust_body is not None:
            mask |= mav.ATT_THRUST_BODY_SET
        elif thrust is None:
            raise ValueError("give thrust or thrust_body")
        if body_rates_frd_rad_s is None:
            mask |= mav.ATT_IGNORE_ROLL_RATE | mav.ATT_IGNORE_PITCH_RATE | mav.ATT_IGNORE_YAW_RATE
            rates = (0.0, 0.0, 0.0)
        else:
            rates = tuple(body_rates_frd_rad_s)
        return self.core.ap.set_attitude_target(self.core.t_us, mask, tuple(q_wxyz), rates,
                                                0.0 if thrust is None else float(thrust), thrust_body)

    def set_position_target(self, x_ned_m, y_ned_m, z_ned_m, yaw_rad=0.0, vx_ned_m_s=None, vy_ned_m_s=None,
                            vz_ned_m_s=None) -> bool:
        """As if SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED) arrived now; None/NaN fields ignored."""
        vals = [x_ned_m, y_ned_m, z_ned_m, vx_ned_m_s, vy_ned_m_s, vz_ned_m_s]
        mask = mav.POS_IGNORE_ACC
        for i, v in enumerate(vals):
            if v is None or (isinstance(v, float) and math.isnan(v)):
                mask |= 1 << i
        if yaw_rad is None:
            mask |= mav.POS_IGNORE_YAW
        mask |= mav.POS_IGNORE_YAW_RATE
        f = [0.0 if v is None else float(v) for v in vals]
        return self.core.ap.set_position_target(self.core.t_us, mav.MAV_FRAME_LOCAL_NED, mask, f[:3], f[3:],
                                                0.0 if yaw_rad is None else float(yaw_rad), 0.0)

    def handle(self, msg: Message) -> VehicleCommandResult | bool:
        """Feed a stack message as the bridge would forward it: AttitudeSetpoint /
        PositionSetpoint (-> bool accepted) or VehicleCommandRequest (-> VehicleCommandResult)."""
        if isinstance(msg, AttitudeSetpoint):
            return self.set_attitude_target(msg.q_wxyz, thrust=msg.thrust, thrust_body=msg.thrust_body,
                                            body_rates_frd_rad_s=msg.body_rates_frd_rad_s)
        if isinstance(msg, PositionSetpoint):
            return self.set_position_target(msg.x_ned_m, msg.y_ned_m, msg.z_ned_m, msg.yaw_rad, msg.vx_ned_m_s,
                                            msg.vy_ned_m_s, msg.vz_ned_m_s)
        if isinstance(msg, VehicleCommandRequest):
            n_acks = len(self._acks)
            try:
                result, txts = self.command(msg.command, mode=msg.mode, force=msg.force, param_name=msg.param_name,
                                            param_value=msg.param_value)
            except ValueError as exc:
                return VehicleCommandResult(t_us=self.time_us, command=msg.command, ok=False, message=str(exc))
            acks = [r for _t, _c, r in self._acks[n_acks:]]
            return VehicleCommandResult(
                t_us=self.time_us, command=msg.command, ok=result == mav.MAV_RESULT_ACCEPTED, result=result,
                result_name=RESULT_NAMES.get(result, str(result)), message=txts[-1] if txts else "",
                acks=acks, status_texts=txts, attempts=1,
                param_value=self.last_param_value if msg.command in ("get_param", "set_param") else None)
        raise TypeError(f"BatchSim cannot handle {type(msg).__name__}")

    # --- stepping -----------------------------------------------------------------------

    def step(self, n: int = 1) -> list[Message]:
        """Advance ``n`` physics steps; the messages produced meanwhile, in time order."""
        out: list[Message] = []
        core = self.core
        end = core.steps + int(n)
        chunk = self._chunk
        while core.steps < end:
            k = core.steps
            m = min(end - k, chunk - (k % chunk))
            core.advance(m)
            self._drain(out)
        return out

    def run_for(self, seconds: float) -> list[Message]:
        return self.step(max(0, round(seconds * self.params.physics_hz)))

    def run_until(self, pred: Callable[[BatchSim], bool], timeout_s: float, every_steps: int = 10,
                  sink: list | None = None) -> bool:
        """Step until ``pred(self)`` is true (checked every ``every_steps``) or timeout; messages
        go to ``sink`` if given."""
        end = self.core.steps + round(timeout_s * self.params.physics_hz)
        while self.core.steps < end:
            msgs = self.step(every_steps)
            if sink is not None:
                sink.extend(msgs)
            if pred(self):
                return True
        return False

    # --- message building ---------------------------------------------------------------

    def _stamp(self, msg: Message) -> Message:
        s = self._seq.get(type(msg), 0) + 1
        self._seq[type(msg)] = s
        msg.seq = s
        msg.pub_us = msg.t_us
        return msg

    def _drain(self, out: list[Message]) -> None:
        core = self.core
        outs = self.outputs
        stamp = self._stamp
        if core.imu_out or core.baro_out:
            want_imu = "imu" in outs
            want_baro = "baro" in outs
            baro = core.baro_out
            bi, nb = 0, len(baro)
            temp = self.params.imu_temperature_c
            for s in core.imu_out:
                t = s[0]
                if core.gps_out:
                    self._drain_gps(out, t)
                while bi < nb and baro[bi][0] < t:
                    if want_baro:
                        out.append(self._baro_msg(baro[bi]))
                    bi += 1
                same = bi < nb and baro[bi][0] == t
                if want_imu:
                    out.append(stamp(ImuSample(
                        t_us=t, accel_m_s2=(s[1], s[2], s[3]), gyro_rad_s=(s[4], s[5], s[6]),
                        accel_dt_s=s[9], gyro_dt_s=s[9], accel_clipping=s[7], gyro_clipping=s[8],
                        pressure_alt_m=baro[bi][1] if same else math.nan, temperature_c=temp)))
                if same:
                    if want_baro:
                        out.append(self._baro_msg(baro[bi]))
                    bi += 1
            if want_baro:
                for j in range(bi, nb):
                    out.append(self._baro_msg(baro[j]))
            core.imu_out.clear()
            baro.clear()
        self._drain_gps(out, None)
        ap = core.ap
        t = core.t_us
        k = core.steps
        if self._acks:
            if "command_ack" in outs:
                for ta, cmd, res in self._acks:
                    out.append(stamp(CommandAck(t_us=ta, command=cmd, result=res,
                                                result_name=RESULT_NAMES.get(res, str(res)))))
            self._acks.clear()
        if ap.texts:
            if "statustext" in outs:
                for tt, sev, txt in ap.texts:
                    out.append(stamp(StatusText(t_us=tt, severity=sev, severity_name=SEVERITY_NAMES[sev], text=txt)))
            ap.texts.clear()
        if k % self._est_div == 0:
            if "local_position" in outs:
                x, y, z, vx, vy, vz = core.sensors.local_position(core.plant, t)
                out.append(stamp(LocalPosition(t_us=t, x_ned_m=x, y_ned_m=y, z_ned_m=z, vx_ned_m_s=vx,
                                               vy_ned_m_s=vy, vz_ned_m_s=vz,
                                               z_reset_counter=core.sensors.z_reset_counter)))
            if "attitude" in outs:
                q, (r, pt, yw), (wx, wy, wz) = core.sensors.attitude(core.plant, t)
                out.append(stamp(Px4Attitude(t_us=t, q_wxyz=q, roll_rad=r, pitch_rad=pt, yaw_rad=yw,
                                             rollspeed_rad_s=wx, pitchspeed_rad_s=wy, yawspeed_rad_s=wz)))
        if "status" in outs:
            key = (ap.armed, ap.nav_state, ap.landed_state, ap.failsafe)
            if key != self._status_key or k % self._status_div == 0:
                self._status_key = key
                out.append(stamp(self._status_msg(t)))
        if k % self._truth_div == 0 and "truth" in outs:
            out.append(stamp(self._truth_msg(t)))

    def _drain_gps(self, out: list[Message], before_us: int | None) -> None:
        """GPS fixes older than ``before_us`` (all when None) as GpsSample, in time order."""
        gps = self.core.gps_out
        n = 0
        want = "gps" in self.outputs
        for tg, lat, lon, alt, vn, ve, _vd in gps:
            if before_us is not None and tg >= before_us:
                break
            n += 1
            if want:
                out.append(self._stamp(GpsSample(
                    t_us=tg, fix_type=3, lat_deg=lat, lon_deg=lon, alt_msl_m=alt,
                    ground_speed_m_s=math.hypot(vn, ve), course_rad=math.atan2(ve, vn) % (2 * math.pi),
                    h_acc_m=0.9, v_acc_m=1.78, vel_acc_m_s=0.4, satellites=10)))
        del gps[:n]

    def _baro_msg(self, b: tuple) -> BaroAltitude:
        t, alt, _hpa, _temp = b
        if self._baro_ref is None:
            self._baro_ref = alt
        return self._stamp(BaroAltitude(t_us=t, pressure_alt_amsl_m=alt, z_ned_m=-(alt - self._baro_ref)))

    def _status_msg(self, t: int) -> VehicleStatus:
        ap = self.core.ap
        main, sub = pm.NAV_STATE_TO_MODE.get(ap.nav_state, (0, 0))
        return VehicleStatus(
            t_us=t, link_up=True, armed=ap.armed, nav_state=ap.nav_state, nav_state_name=ap.nav_state_name,
            main_mode=main, sub_mode=sub, base_mode=ap.base_mode, custom_mode=ap.custom_mode,
            system_status=ap.system_status, landed_state=ap.landed_state,
            landed_state_name=LANDED_STATE_NAMES[ap.landed_state], failsafe=ap.failsafe,
            prearm_ok=ap.prearm_ok(t), battery_remaining_pct=100, sysid=self.sysid,
            link=LinkStats(last_heartbeat_age_s=0.0),
        )

    def _truth_msg(self, t: int) -> GroundTruth:
        return truth_message(self.core, t)


def truth_message(core: SimCore, t: int) -> GroundTruth:
    pl = core.plant
    r, p, y = pl.euler()
    return GroundTruth(
        t_us=t, position_ned_m=(pl.x, pl.y, pl.z), velocity_ned_m_s=(pl.vx, pl.vy, pl.vz),
        q_wxyz=(pl.qw, pl.qx, pl.qy, pl.qz), roll_rad=r, pitch_rad=p, yaw_rad=y,
        angular_velocity_frd_rad_s=(pl.wx, pl.wy, pl.wz), specific_force_frd_m_s2=pl.specific_force_frd(),
        motor_thrust_n=pl.motor_thrusts(), on_ground=pl.on_ground, nav_state_name=core.ap.nav_state_name,
        armed=core.ap.armed,
    )

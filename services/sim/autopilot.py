"""The emulated PX4 for one vehicle: PX4's modules, each in its own file after its PX4 source, wired
as PX4 runs them. Pure: no I/O, no clock; every entry point takes the sim time ``t_us``.

- commander.py: arming, modes, the offboard-loss failsafe, auto-disarm, HEARTBEAT's fields
  (``Autopilot`` is a ``Commander``, so its state is the autopilot's);
- mavlink_receiver.py: the offboard setpoints and the offboard signal;
- navigator.py: Hold, Takeoff, Land, Return;
- land_detector.py: the multicopter land detector;
- position_control.py (mc_pos_control), attitude_control.py (mc_att_control, mc_rate_control, the
  gyro filters), mixer.py (control allocation).

This file is the wiring: which setpoint the position controller flies in each mode (PX4's
flight_mode_manager), PX4's estimate the controllers act on, the commander's tick at the
position rate, and the attitude and rate loop at the control rate. Both the batch API and the
MAVLink shell drive this same object.
"""

from __future__ import annotations

import math

from services.px4 import modes as pm
from services.sim.attitude_control import AttitudeRateControl
from services.sim.commander import Commander
from services.sim.control_math import clip as _clip
from services.sim.control_math import level as _level
from services.sim.dynamics import Plant
from services.sim.land_detector import LandDetectorInput, MulticopterLandDetector
from services.sim.mavlink_receiver import OffboardInput
from services.sim.navigator import Navigator
from services.sim.params import SimParams
from services.sim.position_control import PositionControl

NAN = float("nan")
OFFBOARD, TERMINATION = pm.NAV_OFFBOARD, pm.NAV_TERMINATION
AUTO_TAKEOFF, AUTO_LOITER = pm.NAV_AUTO_TAKEOFF, pm.NAV_AUTO_LOITER


class Autopilot(Commander):
    """PX4's commander with the modules it drives, for one vehicle."""

    def __init__(self, p: SimParams, plant: Plant) -> None:
        params: dict[str, float] = dict(p.px4)
        super().__init__(params, p.boot_arming_delay_s)
        self.p = p
        self.plant = plant
        self.land_detector = MulticopterLandDetector(params)  # land_detector.py
        self.offboard = OffboardInput(params, plant, self.texts, self.counters)  # mavlink_receiver.py
        self.navigator = Navigator(params, (plant.x, plant.y, plant.z))  # navigator.py
        # PX4's estimate (EKF2): what its controllers and land detector act on (set_estimate)
        self.ex, self.ey, self.ez = plant.x, plant.y, plant.z
        self.evx = self.evy = self.evz = 0.0
        self.eq = (plant.qw, plant.qx, plant.qy, plant.qz)
        # mc_pos_control (position_control.py), mc_att_control + mc_rate_control + the control
        # allocator (attitude_control.py, mixer.py)
        self.pos_ctrl = PositionControl(params, p.gravity_m_s2)
        self.att_ctrl = AttitudeRateControl(params)
        self.hover_thrust = p.hover_thrust()  # PX4's hover thrust estimate (converged)
        self._hte_valid_since_us: int | None = None  # hover thrust estimate valid (position control in air)
        # what the position loop hands the attitude loop
        self._att_sp = (1.0, 0.0, 0.0, 0.0)
        self._thrust_sp = 0.0
        self._yaw_ff = NAN
        self._rates_direct: tuple[float, float, float] | None = None  # offboard body-rate setpoint
        self._vz_sp = NAN  # the position controller's vertical velocity setpoint (the land detector's in_descend)

    # --- the commander's hooks (commander.py) ------------------------------------------------

    def signal_ok(self, t_us: int) -> bool:
        return self.offboard.signal_ok(t_us)

    @property
    def offboard_attitude(self) -> bool:
        return self.offboard.offboard_attitude

    @property
    def maybe_landed(self) -> bool:
        return self.land_detector.maybe_landed

    def _on_ground(self) -> bool:
        return self.plant.on_ground

    def _mode_entered(self, nav: int, t_us: int) -> None:
        self.navigator.enter_mode(nav, t_us, (self.ex, self.ey, self.ez), self._est_yaw())

    def _armed(self, t_us: int) -> None:
        self.land_detector.restart(t_us, landed=not self.in_air)
        nv = self.navigator  # PX4's home: the estimate where it armed
        nv.home = (self.ex, self.ey, self.ez if self.plant.on_ground else nv.home[2])
        self._reset_controllers()

    def _disarmed(self) -> None:
        self.land_detector.force_landed()
        self._reset_controllers()

    # --- PX4's estimate, parameters, setpoints -------------------------------------------

    def set_estimate(self, local_position, q_wxyz) -> None:
        """The estimate PX4's controllers use: local position (x, y, z, vx, vy, vz NED) and attitude."""
        self.ex, self.ey, self.ez, self.evx, self.evy, self.evz = local_position
        self.eq = q_wxyz

    def _est_yaw(self) -> float:
        qw, qx, qy, qz = self.eq
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    @property
    def home(self) -> tuple[float, float, float]:
        return self.navigator.home

    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params or not math.isfinite(value):
            return False
        self.params[name] = float(value)
        if name == "MPC_THR_HOVER":
            self.hover_thrust = _clip(float(value), 0.05, 0.95)
        return True


    def set_attitude_target(self, t_us: int, type_mask: int, q, body_rates=(0.0, 0.0, 0.0),
                            thrust: float = 0.0, thrust_body=None) -> bool:
        """SET_ATTITUDE_TARGET (mavlink_receiver.py)."""
        return self.offboard.set_attitude_target(t_us, type_mask, q, body_rates, thrust, thrust_body)

    def set_position_target(self, t_us: int, frame: int, type_mask: int, pos, vel=(0.0, 0.0, 0.0),
                            yaw: float = 0.0, yaw_rate: float = 0.0, acc=(0.0, 0.0, 0.0)) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (mavlink_receiver.py)."""
        return self.offboard.set_position_target(t_us, frame, type_mask, pos, vel, yaw, yaw_rate, acc)

    def _reset_controllers(self) -> None:
        self.att_ctrl.reset()
        self.pos_ctrl.reset()

    @property
    def rate_sp(self) -> tuple[float, float, float]:
        return self.att_ctrl.rate_sp

    @property
    def torque_sp(self) -> tuple[float, float, float]:
        return self.att_ctrl.torque_sp


    # --- the commander's tick (position_hz) ------------------------------------------------

    def update_commander(self, t_us: int) -> None:
        self.check_offboard_loss(t_us)
        if self.armed:  # the land detector only matters armed
            self._land_detector(t_us)
            self.auto_disarm(t_us)
        # navigator transitions: a finished takeoff switches to Hold
        if self.armed and self.nav_state == AUTO_TAKEOFF and self.navigator.takeoff_done(self.ez):
            self._user_mode(t_us, AUTO_LOITER)

    def _land_detector(self, t_us: int) -> None:
        """PX4's MulticopterLandDetector (land_detector.py) on PX4's own estimate and thrust
        setpoint, its verdict taken by the commander."""
        prm = self.params
        hte_valid = (prm["MPC_USE_HTE"] >= 1 and self._hte_valid_since_us is not None
                     and t_us - self._hte_valid_since_us >= 1_000_000)
        gf = self.att_ctrl.gyro_f
        landed = self.land_detector.update(LandDetectorInput(
            t_us=t_us, thrust_sp=self._thrust_sp, hover_thrust=self.hover_thrust, hover_estimate_valid=hte_valid,
            vz_ned_m_s=self.evz, vxy_m_s=math.hypot(self.evx, self.evy), vz_sp_ned_m_s=self._vz_sp,
            climb_rate_control=self.climb_rate_control, rotation_rad_s=math.hypot(gf[0], gf[1])))
        self.land_detected(t_us, landed, self.navigator.landing(self.nav_state))

    @property
    def ground_contact(self) -> bool:
        return self.land_detector.ground_contact

    @property
    def climb_rate_control(self) -> bool:
        """vehicle_control_mode.flag_control_climb_rate_enabled: PX4's position controller runs
        (every mode but offboard attitude / rates and Termination)."""
        if self.nav_state == TERMINATION:
            return False
        sp = self.offboard.setpoint
        return not (self.nav_state == OFFBOARD and sp is not None and sp.kind in ("attitude", "rates"))

    # --- position control (position_hz) -------------------------------------------------

    def update_position(self, t_us: int, dt: float) -> None:
        """The flight mode's setpoint (offboard or the navigator's) through the position controller:
        sets the attitude and thrust setpoints."""
        prm = self.params
        self._rates_direct = None
        self._yaw_ff = NAN
        self._vz_sp = NAN
        if not self.armed or self.nav_state == TERMINATION:
            self._att_sp = _level(self.eq)
            self._thrust_sp = 0.0
            self._hte_valid_since_us = None
            return
        nav = self.nav_state
        sp = self.offboard.setpoint
        if nav == OFFBOARD and sp is not None and sp.kind == "attitude":
            self._att_sp = sp.q
            self._thrust_sp = sp.thrust
            self._yaw_ff = sp.yaw_ff
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        if nav == OFFBOARD and sp is not None and sp.kind == "rates":
            self._att_sp = self.eq  # the attitude loop is off; resume from here
            self._rates_direct = sp.rates
            self._thrust_sp = sp.thrust
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        nv = self.navigator
        hp = nv.hold_pos or (self.ex, self.ey, self.ez)
        pos = [hp[0], hp[1], hp[2]]
        vel_ff = [0.0, 0.0, 0.0]
        acc_ff = [0.0, 0.0, 0.0]
        vel_ctrl = [True, True, True]
        yaw = nv.hold_yaw
        vmax_xy = prm["MPC_XY_CRUISE"]
        vmax_up, vmax_dn = prm["MPC_Z_VEL_MAX_UP"], prm["MPC_Z_VEL_MAX_DN"]
        idle = False
        if nav == OFFBOARD and sp is not None:
            vmax_xy = prm["MPC_XY_VEL_MAX"]
            pos = list(sp.pos)
            vel_ff = [0.0 if math.isnan(v) else v for v in sp.vel]
            acc_ff = [0.0 if math.isnan(a) else a for a in sp.acc]
            for i in range(3):
                if math.isnan(pos[i]) and math.isnan(sp.vel[i]):
                    if math.isnan(sp.acc[i]):
                        pos[i] = hp[i]  # nothing given on this axis: hold
                    else:
                        vel_ctrl[i] = False  # acceleration only (PX4 skips the velocity PID)
            if not math.isnan(sp.yaw):
                yaw = sp.yaw
            elif not math.isnan(sp.yaw_rate):
                yaw = nv.hold_yaw = nv.hold_yaw + sp.yaw_rate * dt
        elif nav != OFFBOARD:  # an auto mode (offboard without a setpoint yet: hold)
            landings = self.navigator.rtl_landings
            tgt = self.navigator.target(nav, t_us, (self.ex, self.ey, self.ez), self.in_air)
            pos, vel_ff, idle = tgt.pos, tgt.vel_ff, tgt.idle
            if self.navigator.rtl_landings != landings:
                self.status_changes += 1
        # on the ground PX4's position controller idles; so it does once the land detector says
        # maybe landed ("if we have maybe_landed, the mc_pos_control goes into idle")
        if idle or (self.in_air and self.maybe_landed):
            self._att_sp = _level(self.eq)
            self._thrust_sp = 0.0
            self.pos_ctrl.reset()
            self._hte_valid_since_us = None
            return
        if self.in_air and self._hte_valid_since_us is None:
            self._hte_valid_since_us = t_us
        elif not self.in_air:
            self._hte_valid_since_us = None
        self._position_control(pos, vel_ff, yaw, dt, vmax_xy, vmax_up, vmax_dn, acc_ff, vel_ctrl)

    def _position_control(self, pos, vel_ff, yaw: float, dt: float, vmax_xy: float, vmax_up: float,
                          vmax_dn: float, acc_ff=(0.0, 0.0, 0.0), vel_ctrl=(True, True, True)) -> None:
        """PX4 PositionControl (position_control.py) on PX4's estimate; the estimator's
        acceleration for the D term is the plant's."""
        pl = self.plant
        out = self.pos_ctrl.update(pos, vel_ff, yaw, dt, vmax_xy, vmax_up, vmax_dn, (self.ex, self.ey, self.ez),
                                   (self.evx, self.evy, self.evz), (pl.ax, pl.ay, pl.az), self.hover_thrust,
                                   acc_ff, vel_ctrl)
        self._att_sp, self._thrust_sp, self._vz_sp = out.att_sp, out.thrust_sp, out.vz_sp_ned_m_s


    # --- attitude + rate control + mixer (control_hz) -----------------------------------

    def update_attitude(self, dt: float, gyro_rad_s=None, q_wxyz=None) -> None:
        """Attitude P + rate PID + mixer (attitude_control.py) on what PX4 measures: the gyro
        sample (filtered as PX4's sensors module does) and the attitude estimate. Without them
        (tests), the truth."""
        pl = self.plant
        if gyro_rad_s is None:
            gyro_rad_s = (pl.wx, pl.wy, pl.wz)
        if q_wxyz is None:
            q_wxyz = (pl.qw, pl.qx, pl.qy, pl.qz)
        ctrl = self.att_ctrl
        ctrl.filter_gyro(gyro_rad_s, dt)
        if not self.armed or self.nav_state == TERMINATION:  # Termination: outputs off
            pl.set_motors(0.0, 0.0, 0.0, 0.0)
            ctrl.reset()
            return
        pl.set_motors(*ctrl.update(q_wxyz, self._att_sp, self._yaw_ff, self._rates_direct, self._thrust_sp,
                                   self.in_air, dt))

"""How the sim's emulated EKF2 errs, beside how EKF2 errs on real PX4 SIH. Pure: no I/O.

``EKF2_SIH_REFERENCE`` holds what real PX4 v1.17 SIH flights of the project's mission showed
(7 flights, PX4's LOCAL_POSITION_NED against HIL_STATE_QUATERNION while armed; per NED axis the
average over flights of |mean|, RMS and worst error). ``local_position_error_stats`` measures the
sim's model the same way over many boots. The model's parameters live in ``SimParams``
(``pos_err_*``, ``vel_err_*``); ``bench/report_fidelity.py`` and the tests compare the two.
"""

from __future__ import annotations

import math

from services.sim.core import SimCore
from services.sim.params import SimParams

EKF2_SIH_REFERENCE = {
    "flights": 7,
    "abs_mean_m": (0.31, 0.16, 0.35),
    "rms_m": (0.33, 0.26, 0.47),
    "worst_m": (0.56, 0.62, 0.88),
    "vz_rms_m_s": 0.18,
}

BOOT_S = 5.0  # PX4 boots this long before arming (its pre-arm window)
RATE_HZ = 50.0  # PX4's controllers read the estimate at this rate


def local_position_error_stats(armed_s: float = 45.0, airborne: tuple[float, float] = (1.0, 40.0), seeds: int = 30,
                               params: SimParams | None = None) -> dict:
    """The emulated EKF2 position error over ``seeds`` boots of a flight armed for ``armed_s``
    and airborne from ``airborne[0]`` to ``airborne[1]`` s after arming (the model depends only on
    that, not on the trajectory): per NED axis the average of |mean|, RMS and worst while armed,
    and the vertical velocity error's RMS."""
    p = params or SimParams()
    sums = {"abs_mean_m": [0.0] * 3, "rms_m": [0.0] * 3, "worst_m": [0.0] * 3, "vz_rms_m_s": 0.0}
    for seed in range(1, seeds + 1):
        core = SimCore(p, seed=seed)
        pl = core.plant
        n = 0
        s1, s2, worst, vz2 = [0.0] * 3, [0.0] * 3, [0.0] * 3, 0.0
        for k in range(int((BOOT_S + armed_s) * RATE_HZ)):
            t = k / RATE_HZ
            thrust = 1.0 if t >= BOOT_S else 0.0  # the rotors turn from arming on
            pl.t0 = pl.t1 = pl.t2 = pl.t3 = thrust
            pl.on_ground = not (BOOT_S + airborne[0] <= t < BOOT_S + airborne[1])
            e = core.sensors.local_position(pl, round(t * 1e6))  # the plant rests at the origin: e is the error
            if t < BOOT_S:
                continue
            n += 1
            for i in range(3):
                s1[i] += e[i]
                s2[i] += e[i] * e[i]
                worst[i] = max(worst[i], abs(e[i]))
            vz2 += e[5] * e[5]
        for i in range(3):
            sums["abs_mean_m"][i] += abs(s1[i] / n) / seeds
            sums["rms_m"][i] += math.sqrt(s2[i] / n) / seeds
            sums["worst_m"][i] += worst[i] / seeds
        sums["vz_rms_m_s"] += math.sqrt(vz2 / n) / seeds
    return {"seeds": seeds, **sums}

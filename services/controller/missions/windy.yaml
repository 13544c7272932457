# The sitl flight in wind (the sim only; SIH has none): 5 m/s from the west with 1 m/s RMS gusts
# (first-order Gauss-Markov per axis, 2 s, seeded by the sim's --seed). Not flown well yet
# (issue 25): our filter's drag model does not carry the wind, its attitude errs by up to 20 deg
# in these gusts, and the cross-check with PX4's attitude ends the flight in PX4's LAND.
name: windy
position_hold: true
wind: {speed_m_s: 5.0, from_deg: 270.0, gust_rms_m_s: 1.0}
steps:
  - takeoff: 2.0
  - hold: 3.0
  - {type: altitude, altitude_m: 5.0, tolerance_m: 0.03, timeout_s: 20}
  - hold: 22.0
  - land: true

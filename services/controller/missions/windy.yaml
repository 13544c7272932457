# The sitl flight in wind (the sim only; SIH has none): 5 m/s from the west with 1 m/s RMS gusts
# (first-order Gauss-Markov per axis, 2 s, seeded by the sim's --seed).
name: windy
position_hold: true
wind: {speed_m_s: 5.0, from_deg: 270.0, gust_rms_m_s: 1.0}
steps:
  - takeoff: 2.0
  - hold: 3.0
  - {type: altitude, altitude_m: 5.0, tolerance_m: 0.03, timeout_s: 20}
  - hold: 22.0
  - land: true

# Take off to 2 m, step to 5 m and back, with position hold, then land.
name: steps
position_hold: true
steps:
  - takeoff: 2.0
  - hold: 3.0
  - {type: altitude, altitude_m: 5.0, timeout_s: 20, tolerance_m: 0.1}
  - hold: 10.0
  - altitude: 2.0
  - hold: 3.0
  - land: true

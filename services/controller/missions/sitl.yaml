# The flight of `flightstack sitl` (compose.yaml): take off, step 2 m -> 5 m, hover 22 s, land.
# The altitude step completes only once settled within 3 cm (tighter than the 2 % band of the
# 3 m step), so the step's own segment in the controller status covers its whole settling.
name: sitl
position_hold: true
steps:
  - takeoff: 2.0
  - hold: 3.0
  - {type: altitude, altitude_m: 5.0, tolerance_m: 0.03, timeout_s: 20}
  - hold: 22.0
  - land: true

# Three-axis moves judged like the altitude step (overshoot, 2 % settling, per axis): take off to
# 5 m, hold the take-off point, move 3 m north and 2 m east, hold, climb back to the point at 3 m.
name: goto
position_hold: true
steps:
  - takeoff: 5.0
  - hold: 10.0
  - goto: {north_m: 3.0, east_m: 2.0}
  - hold: 8.0
  - goto: {north_m: 0.0, east_m: 0.0, up_m: 3.0}
  - hold: 8.0
  - land: true

"""Where the vehicle is in its mission (pure, no I/O): the current step, when it began, whether
its target has settled, and what failed.

The sequencer owns the phases (MISSION, LAND) and the control law; this owns the steps. A
take-off, altitude or goto step is done once the height (and for a goto the horizontal position,
each axis) stays within the step's tolerance, at most its settle speed, for ``settle_s``; a hold
once its duration has passed. A step that does not
settle within its timeout fails the mission: the runner jumps to the final land step and keeps
the reason, so the vehicle still lands and the result says why the mission failed.
"""

from __future__ import annotations

from services.controller.mission import Mission, Step


class MissionRunner:
    def __init__(self, mission: Mission, settle_s: float) -> None:
        self.mission = mission
        self.settle_s = settle_s
        self.index = -1  # no step yet
        self.step_t = 0.0  # when the current step began (our clock, s)
        self.from_alt_m = 0.0  # the altitude the current step started from (its timeout scales with the climb)
        self.move_m = 0.0  # the current step's horizontal move (its timeout scales with it too)
        self.completed = 0
        self.failure = ""  # why the mission failed ("" while it has not)
        self._settle_since: float | None = None
        self._entered: list[int] = []  # the steps entered, in order (a failure jumps over some)

    @property
    def step(self) -> Step | None:
        return self.mission.steps[self.index] if 0 <= self.index < len(self.mission.steps) else None

    @property
    def last_index(self) -> int:
        return len(self.mission.steps) - 1

    def target_m(self) -> float | None:
        """The altitude above the take-off point the current step holds (a hold keeps the last one;
        a step skipped by a failure's jump to the landing never set one)."""
        for i in reversed(self._entered):
            if self.mission.steps[i].altitude_m is not None:
                return self.mission.steps[i].altitude_m
        return None

    def target_north_east_m(self) -> tuple[float, float]:
        """The horizontal point (north, east of the take-off point) the current step holds: the
        latest goto's, each axis on its own; the take-off point before any."""
        north = east = None
        for i in reversed(self._entered):
            st = self.mission.steps[i]
            north = st.north_m if north is None else north
            east = st.east_m if east is None else east
        return (north or 0.0, east or 0.0)

    def enter(self, now: float, index: int, height_m: float) -> Step:
        """Begin step ``index`` (``height_m``: where the vehicle is, if no step held a target yet)."""
        prev_target = self.target_m() if self.index >= 0 else 0.0
        prev_xy = self.target_north_east_m() if self.index >= 0 else (0.0, 0.0)
        if index == self.index + 1 and self.index >= 0:
            self.completed += 1
        self.index = index
        self._entered.append(index)
        self.step_t = now
        self._settle_since = None
        self.from_alt_m = prev_target if prev_target is not None else height_m
        to_xy = self.target_north_east_m()
        self.move_m = abs(complex(to_xy[0] - prev_xy[0], to_xy[1] - prev_xy[1]))
        return self.mission.steps[index]

    def next_index(self, now: float, height_m: float, vz_ned_m_s: float,
                   north_east_error_m: tuple[float, float] = (0.0, 0.0),
                   horizontal_speed_m_s: float = 0.0) -> int | None:
        """The step to enter now, or None to stay in the current one. ``north_east_error_m``: the
        vehicle's horizontal position minus the step's point (a goto settles on it too)."""
        step = self.step
        if step is None:
            return None
        if step.kind in ("takeoff", "altitude", "goto"):
            target = self.target_m()
            vertical_ok = target is None or (abs(height_m - target) <= step.tolerance_m
                                             and abs(vz_ned_m_s) <= step.settle_speed_m_s)
            horizontal_ok = step.kind != "goto" or (
                max(abs(north_east_error_m[0]), abs(north_east_error_m[1])) <= step.tolerance_m
                and horizontal_speed_m_s <= step.settle_speed_m_s)
            if vertical_ok and horizontal_ok:
                self._settle_since = self._settle_since if self._settle_since is not None else now
                if now - self._settle_since >= self.settle_s:
                    return self.index + 1
            else:
                self._settle_since = None
            timeout = step.auto_timeout_s(self.from_alt_m, self.move_m)
            if now - self.step_t > timeout:
                self.failure = (f"step {self.index + 1} ({step.name}) not settled within {timeout:g} s "
                                f"(at {height_m:.2f} m)")
                return self.last_index
        elif step.kind == "hold":
            assert step.duration_s is not None
            if now - self.step_t >= step.duration_s:
                return self.index + 1
        return None

"""Where the vehicle is in its mission (pure, no I/O): the current step, when it began, whether
its target has settled, and what failed.

The sequencer owns the phases (MISSION, LAND) and the control law; this owns the steps. A
take-off or altitude step is done once the height stays within the step's tolerance, at most
its settle speed, for ``settle_s``; a hold once its duration has passed. A step that does not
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
        self.completed = 0
        self.failure = ""  # why the mission failed ("" while it has not)
        self._settle_since: float | None = None

    @property
    def step(self) -> Step | None:
        return self.mission.steps[self.index] if 0 <= self.index < len(self.mission.steps) else None

    @property
    def last_index(self) -> int:
        return len(self.mission.steps) - 1

    def target_m(self) -> float | None:
        """The altitude above the take-off point the current step holds (a hold keeps the last one)."""
        for i in range(self.index, -1, -1):
            if self.mission.steps[i].altitude_m is not None:
                return self.mission.steps[i].altitude_m
        return None

    def enter(self, now: float, index: int, height_m: float) -> Step:
        """Begin step ``index`` (``height_m``: where the vehicle is, if no step held a target yet)."""
        prev_target = self.target_m() if self.index >= 0 else 0.0
        if index == self.index + 1 and self.index >= 0:
            self.completed += 1
        self.index = index
        self.step_t = now
        self._settle_since = None
        self.from_alt_m = prev_target if prev_target is not None else height_m
        return self.mission.steps[index]

    def next_index(self, now: float, height_m: float, vz_ned_m_s: float) -> int | None:
        """The step to enter now, or None to stay in the current one."""
        step = self.step
        if step is None:
            return None
        if step.kind in ("takeoff", "altitude"):
            assert step.altitude_m is not None
            if abs(height_m - step.altitude_m) <= step.tolerance_m and abs(vz_ned_m_s) <= step.settle_speed_m_s:
                self._settle_since = self._settle_since if self._settle_since is not None else now
                if now - self._settle_since >= self.settle_s:
                    return self.index + 1
            else:
                self._settle_since = None
            timeout = step.auto_timeout_s(self.from_alt_m)
            if now - self.step_t > timeout:
                self.failure = (f"step {self.index + 1} ({step.name}) not settled within {timeout:g} s "
                                f"(at {height_m:.2f} m)")
                return self.last_index
        elif step.kind == "hold":
            assert step.duration_s is not None
            if now - self.step_t >= step.duration_s:
                return self.index + 1
        return None

"""A rail step: the vertical offset of the rail at a girder joint (``[scenario.rail_step]``).

At a joint the rail of the next girder may lie ``height`` m lower (z down, as every rail
profile of the toolbox: ``height > 0`` moves the rail towards the magnets and closes the
gap) than the rail before it.  A true step would put Dirac terms into the sensors'
``V r'`` and ``V^2 r''`` inputs, so the step is a C^2 ramp over ``ramp_length`` m centred on
the joint, the quintic smoothstep

    r(x) = h s(u),  s(u) = 10 u^3 - 15 u^4 + 6 u^5,  u = clip((x - x_j) / l + 1/2, 0, 1),

whose slope ``h s'(u) / l`` and curvature ``h s''(u) / l^2`` vanish at both ends of the ramp
(``s' = 30 u^2 (1 - u)^2``, ``s'' = 60 u (1 - u) (1 - 2 u)``): the largest slope is
``1.875 h / l`` at the joint, the largest curvature ``(10 / sqrt 3) h / l^2`` at
``u = 1/2 -+ sqrt(3) / 6``.  The same offset is added to both plates' vertical profiles
(``vertical_left`` and ``vertical_right``); the lateral channels are untouched.

:class:`RailStepProfile` adds the step to any profile with ``evaluate_many`` /
``evaluate`` (the faded-in irregularity of a run), so the step reaches every magnet and
sensor through the same point-to-plate-to-input map as the irregularity
(:class:`~maglev_ctrl.simulation.inputs.RailInputs`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from ..config.params import ParameterError

__all__ = ["RailStep", "RailStepProfile", "STEP_CHANNELS", "scenario_rail_step", "smoothstep5", "with_rail_step"]

# fewer time steps on the ramp under-resolve its V^2 r'' pulse (a warning): at 300 km/h over the
# 0.2 m ramp, a 3 mm step gives a smallest gap of 3.22 / 4.24 / 4.22 mm with dt = 0.5 / 0.25 /
# 0.1 ms (4.8 / 9.6 / 24 steps on the ramp; 3D base case, nonlinear magnets)
MIN_STEPS_ON_RAMP = 20

STEP_CHANNELS = ("vertical_left", "vertical_right")


def smoothstep5(u: np.ndarray, order: int = 0) -> np.ndarray:
    """The quintic smoothstep ``s(u)`` on [0, 1] (0 below, 1 above) or its ``order``-th
    derivative in u (0, 1 or 2)."""
    u = np.asarray(u, dtype=float)
    v = np.clip(u, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    if order == 0:
        return v * v * v * (10.0 + v * (-15.0 + 6.0 * v))
    if order == 1:
        return np.where(inside, 30.0 * v * v * (1.0 - v) ** 2, 0.0)
    if order == 2:
        return np.where(inside, 60.0 * v * (1.0 - v) * (1.0 - 2.0 * v), 0.0)
    raise ValueError(f"smoothstep5: derivative order {order!r}; expected 0, 1 or 2")


@dataclass(frozen=True)
class RailStep:
    """A vertical rail offset of ``height`` (m, z down) ramped over ``ramp_length`` (m)
    centred on the joint at ``position`` (m along the track)."""

    position: float
    height: float
    ramp_length: float

    def __post_init__(self):
        for name in ("position", "height", "ramp_length"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"RailStep.{name}: value {getattr(self, name)!r}; expected a finite number (m)")
        if not self.ramp_length > 0:
            raise ValueError(f"RailStep.ramp_length: value {self.ramp_length!r}; expected a length > 0 m")

    @classmethod
    def from_scenario(cls, sc: Any) -> "RailStep":
        """The step of a :class:`~maglev_ctrl.config.scenario.Scenario` (its ``rail_step`` keys)."""
        return cls(sc.rail_step_position_m, sc.rail_step_height_m, sc.rail_step_ramp_length_m)

    @property
    def is_zero(self) -> bool:
        return self.height == 0.0

    @property
    def extent(self) -> tuple[float, float]:
        """The x range (m) of the ramp."""
        return self.position - 0.5 * self.ramp_length, self.position + 0.5 * self.ramp_length

    def evaluate(self, x: Any, order: int = 0) -> np.ndarray:
        """The offset (order 0, m), its slope (1, m/m) or curvature (2, 1/m) at x."""
        L = self.ramp_length
        u = (np.asarray(x, dtype=float) - self.position) / L + 0.5
        return self.height * smoothstep5(u, order) / L ** order


class RailStepProfile:
    """``profile`` with a :class:`RailStep` added to its vertical channels; any other
    attribute is the wrapped profile's."""

    def __init__(self, profile: Any, step: RailStep):
        self.profile = profile
        self.step = step

    def __getattr__(self, name: str):
        if name in ("profile", "step"):  # not set yet (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(self.profile, name)

    @property
    def is_zero(self) -> bool:
        return self.step.is_zero and bool(getattr(self.profile, "is_zero", False))

    def _inner(self, x: np.ndarray, requests: list[tuple[str, int]]) -> dict:
        if getattr(self.profile, "is_zero", False):
            return {rq: np.zeros(x.shape) for rq in requests}
        if hasattr(self.profile, "evaluate_many"):
            return self.profile.evaluate_many(x, requests)
        return {(ch, o): self.profile.evaluate(ch, x.ravel(), order=o).reshape(x.shape) for ch, o in requests}

    def evaluate_many(self, x: Any, orders: dict[str, int] | Iterable[tuple[str, int]]) -> dict:
        """``{(channel, order): array}`` at x with the step added; ``orders`` as for
        :meth:`~maglev_ctrl.guideway.taper.TaperedProfile.evaluate_many`."""
        x = np.asarray(x, dtype=float)
        if isinstance(orders, dict):
            requests = [(ch, o) for ch, n in orders.items() for o in range(int(n) + 1)]
        else:
            requests = [(ch, int(o)) for ch, o in orders]
        out = dict(self._inner(x, requests))
        if self.step.is_zero:
            return out
        lo, hi = self.step.extent
        if x.size and x.max() <= lo:
            return out
        for ch, o in requests:
            if ch in STEP_CHANNELS:
                out[(ch, o)] = out[(ch, o)] + self.step.evaluate(x, o)
        return out

    def evaluate(self, channel: str, x: Any, order: int = 0) -> np.ndarray:
        """One channel and derivative order at x, step included."""
        return self.evaluate_many(x, [(channel, int(order))])[(channel, int(order))]


def with_rail_step(profile: Any, step: RailStep | None) -> Any:
    """``profile`` with the step added, or ``profile`` itself when there is no step."""
    if step is None or step.is_zero:
        return profile
    return RailStepProfile(profile, step)


def scenario_rail_step(sc: Any, x_front: float, track_length: float) -> RailStep | None:
    """The rail step of a scenario (None without one), checked against the run: the ramp
    must lie ahead of the foremost point of the train at the start (``x_front``, m: the run
    starts from the static state on an even rail) and on the track (``track_length``, m).
    Warns when the ramp is crossed in fewer than :data:`MIN_STEPS_ON_RAMP` time steps
    (RK4 then under-resolves its input)."""
    step = RailStep.from_scenario(sc)
    if step.is_zero:
        return None
    lo, hi = step.extent
    if lo < x_front or hi > track_length:
        raise ParameterError(f"{sc.source}: key 'scenario.rail_step.position_m': value {step.position!r}; expected "
                             f"a joint whose ramp (ramp_length_m = {step.ramp_length!r}) lies within "
                             f"[{x_front:.6g}, {track_length:.6g}] m, ahead of the train at the start and on the track")
    if sc.speed > 0 and step.ramp_length < MIN_STEPS_ON_RAMP * sc.speed * sc.dt_s:
        warnings.warn(f"{sc.source}: key 'scenario.rail_step.ramp_length_m': value {step.ramp_length!r} is crossed "
                      f"in {step.ramp_length / (sc.speed * sc.dt_s):.2f} time steps at {sc.speed_kmh:g} km/h; expected "
                      f">= {MIN_STEPS_ON_RAMP} (a longer ramp or a smaller scenario.dt_s)", stacklevel=3)
    return step

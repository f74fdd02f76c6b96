"""Electromagnet laws of the levitation loops: the linearised one and the nonlinear one.

Both laws work in the same coordinates, the **deviations from the levitated static
state** (the states and inputs of :class:`~maglev_ctrl.vehicle.model.VehicleModel`): gap
``dz``, current ``di``, voltage ``dv``.  The absolute values are ``z_o + dz``,
``i_o + di`` and ``v_o + dv`` (Eq. 12, :class:`~maglev_ctrl.vehicle.model.EMSConstants`),
so the static levitated state is ``x = 0`` for either law.

* :class:`LinearMagnet`: Eqs. (23)-(24) with the constants of Eq. (25).
* :class:`NonlinearMagnet`: the force law of Eq. (18), ``F = (c/4) (i/z)^2``, and the flux
  equation of Eq. (19), ``d(L(z) i)/dt = v - R i`` with ``L(z) = c / (2 z)``, where
  ``c = mu_o N_m^2 A_m``.  As in Eq. (19) the flux gap of a loop is its sensor gap.  The
  paper gives the lateral guidance only as the virtual spring of Eq. (26), so both laws use
  that linear spring.  Optional :class:`MagnetLimits` add the chopper voltage limit, the
  current limit and the unilateral magnet-rail and skid contacts.

Each law has the same two methods, ``forces`` (per magnet: attraction deviation and contact
force) and ``current`` (per loop: current rate and applied voltage), which is all the
vehicle builders of :mod:`maglev_ctrl.vehicle.model` need; they assemble the bodies, the
kinematic maps and the controller once for either law.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..config.params import Params

__all__ = ["MAGNET_MODELS", "LinearMagnet", "MagnetLimits", "NonlinearMagnet", "field_constant", "magnet_law"]

MAGNET_MODELS = ("linear", "nonlinear")


def field_constant(p: Params) -> float:
    """``c = mu_o N_m^2 A_m`` (H*m) of Eqs. (18), (19) and (25)."""
    return p["vehicle.magnet.mu0"] * p["vehicle.magnet.turns"] ** 2 * p["vehicle.magnet.pole_area"]


@dataclass(frozen=True)
class MagnetLimits:
    """Actuator and gap limits of one magnet (``vehicle.limits.*``).

    ``voltage_max`` bounds the absolute coil voltage to ``[-voltage_max, voltage_max]``
    (two-quadrant chopper); ``current_max`` stops the current from rising past it and, with
    ``unidirectional``, the current does not fall below zero (a two-quadrant chopper cannot
    reverse it: without the floor a large negative voltage drives the current through zero,
    where the force ``(c/4)(i/z)^2`` rises again with the voltage falling and the loop turns
    round).  The field force reads the current clipped to ``[0, current_max]``, so an explicit
    step that overshoots a current bound does not act beyond it.  All are exact clippings (``fmin``/``fmax``, ``if_else``), not smooth ones: below the limit the
    model is the unlimited one exactly, and the fixed-step integrator needs no smoothness
    beyond continuity of the state.  With ``contact`` the magnet-rail contact (gap <= 0) and
    the skid contact (gap >= ``skid_gap``) are unilateral spring-dampers, and the field
    force and flux are evaluated at no less than ``field_gap_floor`` (Eq. 18 is singular at
    zero gap; the contact spring carries the load there).
    """

    voltage_max: float
    current_max: float
    contact: bool
    rail_stiffness: float
    rail_damping: float
    unidirectional: bool
    skid_gap: float
    skid_stiffness: float
    skid_damping: float
    field_gap_floor: float

    @classmethod
    def from_params(cls, p: Params) -> "MagnetLimits":
        s = "vehicle.limits."
        return cls(
            voltage_max=p[s + "voltage_max"], current_max=p[s + "current_max"], contact=p[s + "contact"],
            unidirectional=p[s + "unidirectional_current"],
            rail_stiffness=p[s + "rail_contact_stiffness"], rail_damping=p[s + "rail_contact_damping"],
            skid_gap=p[s + "skid_gap"], skid_stiffness=p[s + "skid_stiffness"],
            skid_damping=p[s + "skid_damping"], field_gap_floor=p[s + "field_gap_floor"])


class LinearMagnet:
    """Eqs. (23)-(24): ``dF = k_i di - k_em dz``, ``di' = (k_em/k_i) dz_s' - (R/L_o) di + dv/L_o``."""

    name = tag = "linear"

    def __init__(self, ems, resistance: float):
        self.ems = ems
        self.R = resistance

    def forces(self, i_m, gap_m, zrate_m):
        """``(dF, contact)`` per magnet from its current and gap deviations ``i_m``, ``gap_m`` and
        vertical velocity ``zrate_m``; ``contact`` is ``None`` (no contact in the linear law)."""
        ems = self.ems
        return ems.k_i * i_m - ems.k_em * gap_m, None  # Eq. (23)

    def current(self, cur, gap_s, gapd_s, v_dev):
        """``(di/dt, applied voltage deviation)`` per loop from the loop current ``cur``, the sensor
        gap and gap rate and the commanded voltage deviation ``v_dev``."""
        ems, R, L = self.ems, self.R, self.ems.L_o
        return (ems.k_em / ems.k_i) * gapd_s - (R / L) * cur + v_dev / L, v_dev  # Eq. (24)


class NonlinearMagnet:
    """Eqs. (18)-(19) about the static state, optionally with :class:`MagnetLimits`.

    ``limits=None`` is the plain Eqs. (18)-(19) model: no clipping operation in the graph.
    """

    name = "nonlinear"

    def __init__(self, ems, resistance: float, c: float, z_o: float, limits: MagnetLimits | None = None):
        self.ems, self.R, self.c, self.z_o = ems, resistance, c, z_o
        self.limits = limits
        self.tag = "nonlinear" if limits is not None else "nonlinear-unlimited"

    def force(self, i_abs, z_abs):
        """Eq. (18): attraction of one magnet at absolute current and gap (N)."""
        return (self.c / 4.0) * (i_abs / z_abs) ** 2

    def current_rate(self, i_abs, z_abs, z_rate, v_abs):
        """Eq. (19) solved for di/dt: ``(c/2) d(i/z)/dt = v - R i``."""
        return (2.0 * z_abs / self.c) * (v_abs - self.R * i_abs) + i_abs * z_rate / z_abs

    def _contact(self, z_m, zrate_m):
        """Unilateral contact force on each magnet (+ = downward, away from the rail)."""
        lim = self.limits
        pen_r = -z_m
        f_rail = ca.if_else(pen_r > 0, ca.fmax(0, lim.rail_stiffness * pen_r - lim.rail_damping * zrate_m), 0)
        pen_s = z_m - lim.skid_gap
        f_skid = ca.if_else(pen_s > 0, ca.fmax(0, lim.skid_stiffness * pen_s + lim.skid_damping * zrate_m), 0)
        return f_rail - f_skid

    def _contact_on(self) -> bool:
        return self.limits is not None and self.limits.contact

    def _field_gap(self, gap):
        z = self.z_o + gap
        return ca.fmax(z, self.limits.field_gap_floor) if self._contact_on() else z

    def _field_gap_rate(self, gap, gap_rate):
        """The rate of :meth:`_field_gap`: zero while the gap is held at the floor, so that the
        flux (c/2) i / z of Eq. (19) is the one of the held gap (else the current would follow
        the contact penetration, i z_rate / floor, while the force does not)."""
        if not self._contact_on():
            return gap_rate
        return ca.if_else(self.z_o + gap > self.limits.field_gap_floor, gap_rate, 0)

    def _field_current(self, i_abs):
        """The current the field force reads: clipped to the current bounds, if any."""
        lim = self.limits
        if lim is None:
            return i_abs
        i_abs = ca.fmin(i_abs, lim.current_max)
        return ca.fmax(i_abs, 0) if lim.unidirectional else i_abs

    def forces(self, i_m, gap_m, zrate_m):
        """As :meth:`LinearMagnet.forces`; ``contact`` is zero when contact is disabled."""
        dF = self.force(self._field_current(self.ems.i_o + i_m), self._field_gap(gap_m)) - self.ems.F_o
        contact = self._contact(self.z_o + gap_m, zrate_m) if self._contact_on() else ca.SX.zeros(gap_m.shape)
        return dF, contact

    def current(self, cur, gap_s, gapd_s, v_dev):
        """As :meth:`LinearMagnet.current`, with the voltage and current limits if any."""
        ems, lim = self.ems, self.limits
        v_abs = ems.v_o + v_dev
        if lim is not None:
            v_abs = ca.fmin(ca.fmax(v_abs, -lim.voltage_max), lim.voltage_max)
        i_abs = ems.i_o + cur
        cur_dot = self.current_rate(i_abs, self._field_gap(gap_s), self._field_gap_rate(gap_s, gapd_s), v_abs)
        if lim is not None:
            cur_dot = ca.if_else(ca.logic_and(i_abs >= lim.current_max, cur_dot > 0), 0, cur_dot)
            if lim.unidirectional:
                cur_dot = ca.if_else(ca.logic_and(i_abs <= 0, cur_dot < 0), 0, cur_dot)
        return cur_dot, v_abs - ems.v_o


def magnet_law(p: Params, ems, magnet: str = "linear", limits: bool = True):
    """The law named ``magnet`` (one of :data:`MAGNET_MODELS`) for the parameters ``p``.

    ``limits``: the nonlinear law takes ``vehicle.limits.*`` (else no limits at all).
    """
    R = p["vehicle.magnet.resistance"]
    if magnet == "linear":
        return LinearMagnet(ems, R)
    if magnet == "nonlinear":
        lim = MagnetLimits.from_params(p) if limits else None
        return NonlinearMagnet(ems, R, field_constant(p), p["vehicle.magnet.nominal_gap"], lim)
    raise ValueError(f"magnet model: value {magnet!r}; expected one of {', '.join(map(repr, MAGNET_MODELS))}")

"""Smooth irregularity inputs inside the CasADi graph, for the adaptive (CVODES) path.

The fixed-step path samples the rail profile ``r(x)`` of every plate exactly at each
RK4 stage (:class:`~.inputs.RailInputs`).  An adaptive integrator needs the inputs as
smooth functions of time it can evaluate anywhere: here every plate channel of the
(faded-in) profile is interpolated by one B-spline ``s(x)`` of degree
:data:`DEGREE` on a uniform grid of spacing ``dx`` over the stretch the run's points
cover, and a point at ``x_p(t) = X_i + V t + offset`` reads ``s(x_p)``, ``V s'(x_p)`` and
``V^2 s''(x_p)``.  The three are the spline and its exact derivatives (the same
piecewise polynomial and its derivatives, written out in the graph), so the rate and
acceleration inputs are exactly the time derivatives of the displacement input.  With
degree 5, ``s''`` is a cubic spline: every input is C^2 in time and the right-hand side
is smooth between support crossings.

How it differs from the fixed-step inputs: by the interpolation error ``s^(k) - r^(k)``
only, which :meth:`SplineRailInputs.difference` measures on a grid eight times finer
than the knots (against the fast evaluator of the profile).  With the default band
(shortest wavelength 1 m) and ``dx = 0.05`` m it is about 1e-8 of the largest
value for ``s``, 1e-6 for ``s'`` and 1e-4 for ``s''`` (README, *Reference path*),
largest where the fade-in's curvature jumps (the raised cosine is C^1 there, the
spline C^4).
"""

from __future__ import annotations

from typing import Any, Sequence

import casadi as ca
import numpy as np

from ..vehicle.interface import VehicleInterface

__all__ = ["SplineRailInputs", "DEGREE", "BASIS", "KNOT_SPACING_M", "spline_range"]

DEGREE = 5  # the second derivative (the sensor acceleration input) is then a C^2 cubic spline
#: the quintic uniform B-spline on one knot interval: the basis functions B_{mu-5+r}(tau),
#: r = 0..5, are ``[1, tau, ..., tau^5] @ BASIS[:, r]`` (tau in [0, 1) the local coordinate)
BASIS = np.array([[1, 26, 66, 26, 1, 0],
                  [-5, -50, 0, 50, 5, 0],
                  [10, 20, -60, 20, 10, 0],
                  [-10, 20, 0, -20, 10, 0],
                  [5, -20, 30, -20, 5, 0],
                  [-1, 5, -10, 10, -5, 1]], float) / 120.0
BASIS.setflags(write=False)
KNOT_SPACING_M = 0.05  # 20 knots per 1 m wavelength (the default band's shortest)
_PAD = 8  # knots beyond the covered stretch at each end (the spline's end conditions stay outside)


def spline_range(X0: Sequence[float], extent: tuple[float, float], speed: float, t_end: float) -> tuple[float, float]:
    """The stretch of track (m) the points of vehicles starting at ``X0`` cover from t = 0
    to ``t_end`` at ``speed``; ``extent`` is the (rearmost, foremost) point offset."""
    X0 = np.asarray(X0, float)
    lo, hi = float(X0.min() + extent[0]), float(X0.max() + extent[1])
    travel = speed * t_end
    return min(lo, lo + travel), max(hi, hi + travel)


class SplineRailInputs:
    """The rail inputs of the vehicles starting at ``X0`` (m), moving at ``speed`` (m/s),
    from quintic B-splines of ``profile`` (any profile with ``evaluate_many``, usually a
    :class:`~maglev_ctrl.guideway.taper.TaperedProfile`) over ``x_range`` (m).

    The spline has uniform knots ``x_j = x_lo + j dx`` and interpolates the profile at
    every knot; its two extra conditions at each end are the profile's exact slope and
    curvature there.  Inside the graph a point at x finds its knot interval
    ``mu = floor((x - x_lo) / dx)`` and the six coefficients of that interval by one table
    look-up (a CasADi linear interpolant read at an integer, which returns the stored
    row exactly), then evaluates :data:`BASIS` in the local coordinate: every operation is
    SX, so a right-hand side built on these inputs stays an SX graph (its exact Jacobian
    is symbolic)."""

    def __init__(self, profile: Any, iface: VehicleInterface, n_inputs: int, X0: Sequence[float], speed: float,
                 x_range: tuple[float, float], dx: float = KNOT_SPACING_M):
        from scipy.interpolate import make_interp_spline

        self.iface, self.n_inputs = iface, int(n_inputs)
        self.X0, self.speed = np.asarray(X0, float), float(speed)
        self.profile, self.dx, self.degree = profile, float(dx), DEGREE
        self._groups = iface.rail_input_groups()
        self.channels = tuple(sorted({r.channel for r in iface.rail_inputs}))
        self.is_zero = bool(getattr(profile, "is_zero", False)) or not self.channels
        lo, hi = x_range
        n = int(np.ceil((hi - lo) / self.dx)) + 2 * _PAD + 1
        self.x = lo - _PAD * self.dx + self.dx * np.arange(n)
        self.spline = None
        if self.is_zero:
            return
        k = DEGREE
        vals = profile.evaluate_many(self.x[[0, -1]], {ch: 2 for ch in self.channels})
        ends = [[(o, np.array([vals[(ch, o)][e] for ch in self.channels])) for o in (1, 2)] for e in (0, 1)]
        Y = np.column_stack([profile.evaluate_many(self.x, {ch: 0 for ch in self.channels})[(ch, 0)]
                             for ch in self.channels])
        knots = self.x[0] + self.dx * np.arange(-k, n + k)
        self.spline = make_interp_spline(self.x, Y, k=k, t=knots, bc_type=(ends[0], ends[1]))
        c = self.spline.c  # (n + k - 1, channels): B_j for j = 0..n+k-2, B_j starts at knot j
        # row mu (knot interval [x_mu, x_mu+1]): the coefficients of B_mu .. B_mu+5, channel fastest
        self._table = np.stack([c[r:r + n - 1] for r in range(k + 1)], axis=1).reshape(n - 1, -1)
        self._lookup = ca.interpolant("spline_rows", "linear", [np.arange(n - 1, dtype=float)],
                                      self._table.ravel())

    # ------------------------------------------------------------ evaluation
    def _at(self, xp):
        """Value, slope and curvature of every channel at ``xp`` (SX or MX scalar): three
        column vectors of len(channels)."""
        m, n_rows = len(self.channels), self._table.shape[0]
        u = (xp - self.x[0]) / self.dx
        mu = ca.fmin(ca.fmax(ca.floor(u), 0), n_rows - 1)
        tau = u - mu
        C = ca.reshape(self._lookup(mu), m, DEGREE + 1).T  # (6, m): coefficients of B_mu+r, r = 0..5
        powers = [tau ** i for i in range(DEGREE + 1)]
        d1 = [i * tau ** (i - 1) if i else 0 for i in range(DEGREE + 1)]
        d2 = [i * (i - 1) * tau ** (i - 2) if i > 1 else 0 for i in range(DEGREE + 1)]
        B = ca.DM(BASIS)
        return [ca.mtimes(ca.mtimes(ca.horzcat(*p), B), C).T / self.dx ** o for o, p in enumerate((powers, d1, d2))]

    def expressions(self, t, vehicles: Sequence[int] | None = None):
        """The inputs at the symbolic time ``t`` (SX or MX): a column (n_inputs * n_vehicles),
        vehicle by vehicle, in the order of :class:`~.inputs.RailInputs`."""
        vehicles = list(range(len(self.X0))) if vehicles is None else list(vehicles)
        nu, V = self.n_inputs, self.speed
        sym = type(t)
        if self.is_zero:
            return sym.zeros(nu * len(vehicles), 1)
        scale = (1.0, V, V * V)  # d^n/dt^n = V^n d^n/dx^n
        cols = []
        for i in vehicles:
            u = [sym(0)] * nu
            for offset, items in self._groups.items():
                vals = self._at(self.X0[i] + offset + V * t)
                for r in items:
                    u[r.column] = scale[r.order] * vals[r.order][self.channels.index(r.channel)]
            cols.append(ca.vertcat(*u))
        return ca.vertcat(*cols)

    def function(self, vehicles: Sequence[int] | None = None) -> ca.Function:
        """``u(t)``: the inputs as a CasADi (SX) function of time."""
        t = ca.SX.sym("t")
        return ca.Function("spline_rail_inputs", [t], [self.expressions(t, vehicles)], ["t"], ["u"])

    def __call__(self, t: np.ndarray, vehicles: Sequence[int] | None = None) -> np.ndarray:
        """The inputs at times ``t`` (array (n_inputs * n_vehicles, len(t))), evaluated by the
        same CasADi expressions the integrator sees."""
        t = np.asarray(t, float).ravel()
        n = len(self.X0) if vehicles is None else len(list(vehicles))
        if self.is_zero or t.size == 0:
            return np.zeros((self.n_inputs * n, t.size))
        return self.function(vehicles).map(t.size)(t[None, :]).full()

    # ------------------------------------------------------------ against the sampled profile
    def difference(self, per_knot: int = 8, x_range: tuple[float, float] | None = None) -> dict:
        """The interpolation error against the profile itself: for derivative order k = 0, 1, 2,
        ``{k: (largest |s^(k) - r^(k)| over the channels, largest |r^(k)|, x of the
        largest error)}`` on a grid ``per_knot`` times finer than the knots (offset from
        them), over ``x_range`` (default: the covered stretch, without the padding)."""
        lo, hi = x_range if x_range is not None else (self.x[_PAD], self.x[-1 - _PAD])
        n = int(np.ceil((hi - lo) / self.dx * per_knot))
        xs = lo + (np.arange(n) + 0.37) * (hi - lo) / n
        if self.is_zero:
            return {k: (0.0, 0.0, float("nan")) for k in range(3)}
        ref = self.profile.evaluate_many(xs, {ch: 2 for ch in self.channels})
        out = {}
        for k in range(3):
            err = np.abs(self.spline(xs, k) - np.column_stack([ref[(ch, k)] for ch in self.channels]))
            j = int(np.argmax(err.max(axis=1)))
            out[k] = (float(err.max()), float(max(np.abs(ref[(ch, k)]).max() for ch in self.channels)),
                      float(xs[j]))
        return out

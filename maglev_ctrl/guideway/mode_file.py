"""Guideway modes as data: the tabulated-modes model and its files (CSV and NPZ).

A *guideway unit* is one structural unit (a simple span, a continuous girder over several
spans, a switch beam) on local x in [0, L].  It is described by its modes: for mode n the
family (``'vertical'``, ``'lateral'``, ``'torsion'`` or ``'coupled'``), the natural circular
frequency omega_n (rad/s), the modal damping ratio zeta_n and the **mass-normalised section
shapes** sampled on a grid x_0 = 0 < x_1 < ... < x_m = L:

* ``w_n(x)`` vertical deflection of the section centroid, positive **down** (m per unit
  modal coordinate; unit 1/sqrt(kg), since ``q`` is in sqrt(kg)*m),
* ``v_n(x)`` lateral deflection, positive +y (1/sqrt(kg)),
* ``theta_n(x)`` twist about x (rad per unit modal coordinate; 1/sqrt(kg*m^2)),

as in Eq. (29) of the paper.  With ``H_g`` the height from the centroid to the reaction
plate, the rail point at lateral position ``e_y`` moves by ``w + e_y theta`` vertically and
``v - H_g theta`` laterally for every mode, so torsional and coupled modes need no special
case (:meth:`TabulatedModes.rail_shapes`).  Optional: the vertical and lateral bending
moments per unit modal coordinate at the grid points (``My_n = -E I_y w_n''``,
``Mz_n = -E I_z v_n''``, N/sqrt(kg)), for stress recovery (divide by the section modulus).

Mass normalisation.  The file carries the girder's mass per length mu (kg/m) and its
torsional mass inertia per length I_theta (kg*m^2/m), constant along the unit, and per mode
the part ``lumped_fraction`` of the modal mass carried by masses that are not on the
girder (piers, bearing masses; 0 for a bare girder), and the section stiffnesses E I_y,
E I_z, G J (N*m^2; the simulation recovers moments and torques from them).  A mode is
mass-normalised when::

    integral_0^L ( mu (w_n^2 + v_n^2) + I_theta theta_n^2 ) dx + lumped_fraction_n = 1

The integral is evaluated exactly on the interpolant (Gauss-Legendre, 4 points per grid
interval, exact for the degree-6 square of a cubic) and checked against a tolerance the
reader is given (``mass_tol``).

Interpolation.  Between grid points the shapes are **cubic splines** (scipy
``CubicSpline``, not-a-knot ends), so phi, phi' and phi'' are continuous (C^2), as the gap
sensors and the moving-load terms need.  Cubic rather than quintic because C^2 is exactly
the smoothness of a beam mode at an intermediate support or a bearing (the shear, phi''',
jumps there): a cubic spline has a piecewise-constant third derivative and follows such a
jump without ringing, while a quintic spline (C^4) oscillates around it.  The price is
the O(h^2) convergence of phi'' (O(h^4) for phi); the error against the analytic span is
tested (tests/test_mode_file.py).  Outside [0, L) every shape is zero (as for the analytic
spans of :mod:`.girder`).  One evaluator (:class:`PiecewiseCubic`) serves everything: the
NumPy methods here and the mode-provider protocol of the layout's modal model
(:meth:`TabulatedModes.section_shapes`) in NumPy and in the compiled kernel (CasADi).  It
keeps scipy's piecewise coefficients (the terms below the square of the double precision
of their column set to zero), locates a point's grid interval once for all modes
(``floor(x n / L)`` on a uniform grid, a search otherwise) and evaluates each mode's cubic
and its derivatives by Horner's rule from the interval's coefficients (in the compiled
kernel one function per distinct point that reads them in place).

CSV layout (one file per unit, UTF-8, comma separated; ``pandas.read_csv(f, comment='#')``
reads the shape table directly)::

    # maglev_ctrl mode file, format 1
    # name = two_span_girder
    # length [m] = 50.0
    # H_g [m] = 0.8
    # mass_per_length [kg/m] = 3360.0
    # torsional_inertia_per_length [kg*m^2/m] = 2241.0
    # EI_y [N*m^2] = 1.413e10
    # EI_z [N*m^2] = 8.28e9
    # GJ [N*m^2] = 7.71e9
    # modes = 3
    # mode, family, omega [rad/s], zeta [-], lumped_fraction [-]
    # 1, vertical, 32.38, 0.02, 0.0
    # 2, lateral, 24.79, 0.02, 0.0
    # 3, torsion, 233.1, 0.02, 0.0
    x [m], w_1 [1/sqrt(kg)], v_1 [1/sqrt(kg)], theta_1 [1/sqrt(kg*m^2)], w_2 [1/sqrt(kg)], ...
    0.0, 0.0, 0.0, 0.0, ...

The header lines are required in this order; the shape table has one column ``x`` and,
for every mode n, the three columns ``w_n``, ``v_n``, ``theta_n`` (any order, with the
units shown), optionally ``My_n [N/sqrt(kg)]`` and ``Mz_n [N/sqrt(kg)]`` for every mode.
Numbers are written with Python's shortest round-trip repr, so write -> read is bit for
bit.  NPZ layout: the same content as arrays ``format`` (=1), ``name``, ``length``,
``H_g``, ``mass_per_length``, ``torsional_inertia_per_length``, ``EI_y``, ``EI_z``, ``GJ``,
``family`` (strings),
``omega``, ``zeta``, ``lumped_fraction`` (n_modes), ``x`` (n_x), ``w``, ``v``, ``theta``
and optionally ``My``, ``Mz`` (n_x, n_modes), and ``units`` (a JSON object name -> unit);
read with ``allow_pickle=False``.

Every check of a file raises :class:`~maglev_ctrl.config.params.ParameterError` naming
the file, the line/row and column (or array and index), the value and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from ..config.params import ParameterError
from .modal import FAMILIES, NUMPY, ModeSpec, Ops

__all__ = [
    "MODE_FAMILIES",
    "FORMAT_VERSION",
    "UNITS",
    "ModeSpec",
    "TabulatedModes",
    "PiecewiseCubic",
    "write_modes",
    "read_modes",
    "write_modes_csv",
    "read_modes_csv",
    "write_modes_npz",
    "read_modes_npz",
]

MODE_FAMILIES = FAMILIES  # the modal model's families (one definition)
FORMAT_VERSION = 1
UNITS = {
    "length": "m", "H_g": "m", "mass_per_length": "kg/m", "torsional_inertia_per_length": "kg*m^2/m",
    "EI_y": "N*m^2", "EI_z": "N*m^2", "GJ": "N*m^2",
    "omega": "rad/s", "zeta": "-", "lumped_fraction": "-", "x": "m",
    "w": "1/sqrt(kg)", "v": "1/sqrt(kg)", "theta": "1/sqrt(kg*m^2)", "My": "N/sqrt(kg)", "Mz": "N/sqrt(kg)",
}
SHAPES = ("w", "v", "theta")
MOMENTS = ("My", "Mz")
_GAUSS_T, _GAUSS_W = np.polynomial.legendre.leggauss(4)
TINY = 2.0 ** -104  # spline terms below TINY x their column's peak are zero (PiecewiseCubic)


class _Where:
    """Turns an (array, row, mode) location into the words of an error message."""

    def __init__(self, source: str, first_line: int | None = None):
        self.source = source
        self.first_line = first_line  # CSV: line number of the first shape row; NPZ: None

    def row(self, i: int) -> str:
        return f"line {self.first_line + i}" if self.first_line is not None else f"row {i}"

    def cell(self, name: str, i: int, n: int | None = None) -> str:
        if self.first_line is not None:
            col = f"column '{name}'" if n is None else f"column '{name}_{n + 1}'"
        else:
            col = f"array '{name}'" if n is None else f"array '{name}' column {n} (mode {n + 1})"
        return f"{self.source}: {self.row(i)}, {col}"

    def mode(self, name: str, n: int) -> str:
        return f"{self.source}: mode {n + 1}, field '{name}'"


class PiecewiseCubic:
    """The not-a-knot cubic splines (scipy ``CubicSpline``) of the columns of a table on one
    grid, kept as runtime data, and THE evaluator of them for every back end (:class:`Ops`).

    ``data`` (a flat float array): a head, then one block per grid interval k,
    ``[x_k, c0 (n_cols), c1 (n_cols), c2 (n_cols), c3 (n_cols)]``, the coefficients of
    ``s(x) = c0 + c1 t + c2 t^2 + c3 t^3``, ``t = x - x_k`` (scipy's own piecewise form,
    ``CubicSpline.c``).  On a uniform grid (``x_k = k L / n``, to 4 ulp) the head is
    ``[n / L]`` and the interval of a point is ``floor(x n / L)``; otherwise the head is the
    grid and the interval is searched (:meth:`Ops.interval`).

    Round-off below the double precision of the column is zero: the spline of a column that
    is exactly zero over part of the grid (a torsion mode outside its span) rings there,
    decaying by 2 - sqrt(3) per interval, to 1e-200 of its peak after 350 intervals and
    on into subnormal numbers; the kernel multiplies such values with each other (the
    loads of a mode, then its state, times its shapes again), and an underflowing product
    takes the processor a hundred times longer than a normal one (3-span girder of 60
    modes: 2.3 us of a 30 us coupled step).  Every coefficient whose term on its interval,
    ``|c_p| h^p``, is below :data:`TINY` (2^-104, the square of the double precision) times
    the column's peak is set to zero: the interpolant moves by less than 4 TINY of the peak,
    fifteen orders of magnitude below the round-off of the peak."""

    def __init__(self, x: np.ndarray, values: np.ndarray):
        x = np.asarray(x, dtype=float)
        c = CubicSpline(x, values, axis=0, bc_type="not-a-knot").c  # (4, n_int, n_cols), highest power first
        term = np.abs(c) * np.diff(x)[None, :, None] ** np.arange(3, -1, -1)[:, None, None]
        c = np.where(term < TINY * np.max(np.abs(values), axis=0)[None, None, :], 0.0, c)
        self.n_int, self.n_cols = int(x.size - 1), int(c.shape[2])
        k = np.arange(x.size)
        self.uniform = bool(np.all(np.abs(x - k * (x[-1] / self.n_int)) <= 4 * np.finfo(float).eps * x[-1]))
        head = np.array([self.n_int / x[-1]]) if self.uniform else x
        blocks = np.concatenate([x[:-1, None], c[3], c[2], c[1], c[0]], axis=1)
        self.head = int(head.size)
        self.block = int(blocks.shape[1])  # 1 + 4 n_cols
        self.data = np.concatenate([head, blocks.ravel()])

    def evaluate(self, ops: Ops, x: Any, length: Any, data: Any, orders: Sequence[int],
                 cols: Sequence[int] | None = None) -> dict[int, Any]:
        """``{order: S}`` with ``S`` (n_points x len(cols)) the splines of the columns ``cols``
        (default all, in that order) of ``data`` (laid out as :attr:`data`) or their
        x-derivative of that order (0 to 3) at the points ``x`` (an ``ops.column``), which
        are first clamped to ``[0, length]``.  Each point's interval is located once; the
        values of all orders share ``t`` and ``c3 t`` (Horner).  NumPy evaluates a subset of
        the columns from their own coefficients (:meth:`columns`), CasADi by one pointwise
        function of the point (:attr:`Ops.pointwise`) that reads the interval's coefficients
        in place, a contiguous run of ``cols`` at a time: the same operations on the same
        numbers in both."""
        orders = tuple(orders)
        bad = [o for o in orders if o not in (0, 1, 2, 3)]
        if bad:
            raise ParameterError(f"spline derivative order {bad[0]!r}; expected 0, 1, 2 or 3")
        every = list(range(self.n_cols))
        cols = every if cols is None else [int(j) for j in cols]
        if ops.name == "numpy" and cols != every:
            sub, sub_data = self.columns(data, cols)
            return sub.evaluate(ops, x, length, sub_data, orders)
        runs: list[tuple[int, int]] = []  # cols as runs of consecutive columns [j0, j1)
        for j in cols:
            if runs and runs[-1][1] == j:
                runs[-1] = (runs[-1][0], j + 1)
            else:
                runs.append((j, j + 1))
        if not runs:
            return {o: ops.hstack([], int(x.shape[0])) for o in orders}
        name = f"spline_{self.n_int}_{self.n_cols}_{int(self.uniform)}_{runs}_{orders}"
        outs = ops.pointwise(name, lambda o, xp, L, d: self._runs(o, xp, L, d, orders, runs), x, (length, data))
        m = len(runs)
        return {o: outs[i * m] if m == 1 else ops.join(outs[i * m:(i + 1) * m]) for i, o in enumerate(orders)}

    def _runs(self, ops: Ops, x: Any, length: Any, data: Any, orders: tuple[int, ...],
              runs: Sequence[tuple[int, int]]) -> list[Any]:
        """The values of :meth:`evaluate` for every order (outer) and run of columns (inner)."""
        x = ops.fmin(ops.fmax(x, 0.0), length)
        if self.uniform:
            k = ops.fmin(ops.fmax(ops.floor(x * data[0]), 0.0), self.n_int - 1.0)
        else:
            k = ops.interval(data[:self.head], x)
        rows = ops.take(data, self.head + self.block * k, self.block)
        n = self.n_cols
        t = x - rows[:, 0]
        vals = []
        for j0, j1 in runs:
            c0, c1, c2, c3 = (rows[:, 1 + p * n + j0:1 + p * n + j1] for p in range(4))
            a = ops.scale_rows(c3, t)
            terms = {0: lambda: c0 + ops.scale_rows(c1 + ops.scale_rows(c2 + a, t), t),
                     1: lambda: c1 + ops.scale_rows(2.0 * c2 + 3.0 * a, t),
                     2: lambda: 2.0 * c2 + 6.0 * a,
                     3: lambda: 6.0 * c3}
            vals.append({o: terms[o]() for o in orders})
        return [v[o] for o in orders for v in vals]

    def columns(self, data: np.ndarray, cols: Sequence[int]) -> tuple["PiecewiseCubic", np.ndarray]:
        """The splines of the columns ``cols`` alone (NumPy ``data`` laid out as :attr:`data`):
        ``(evaluator, its data)``, the coefficients copied unchanged, so that evaluating them
        gives the same bits as those columns of the whole table at a fraction of the cost."""
        n, cols = self.n_cols, [int(j) for j in cols]
        blocks = np.asarray(data, dtype=float)[self.head:].reshape(self.n_int, self.block)
        pick = [0] + [1 + p * n + j for p in range(4) for j in cols]
        sub = object.__new__(PiecewiseCubic)
        sub.n_int, sub.n_cols, sub.uniform, sub.head = self.n_int, len(cols), self.uniform, self.head
        sub.block = 1 + 4 * len(cols)
        sub.data = np.concatenate([np.asarray(data, dtype=float)[:self.head], blocks[:, pick].ravel()])
        return sub, sub.data


@dataclass(frozen=True, eq=False)
class TabulatedModes:
    """Modes of one guideway unit on local x in [0, length] (see the module docstring).

    Arrays: ``x`` (n_x,), ``family`` (n_modes,) strings, ``omega``, ``zeta``,
    ``lumped_fraction`` (n_modes,), ``w``, ``v``, ``theta`` and optionally ``My``, ``Mz``
    (n_x, n_modes).  Construction checks everything (``source`` names the origin in the
    messages); the mass normalisation is checked by :meth:`check_mass_normalisation`.

    ``runtime_shapes`` chooses how the compiled kernel gets the spline coefficients: False
    (default) compiles them into the kernel as constant arrays (:meth:`shape_data` is
    empty, :meth:`structure_key` holds their hash: one build per table); True passes them
    as runtime data (one build per structure, shared by every table of the same grid and
    mode list).  The evaluation is the same; the kernel reads its runtime parameters in
    place, and the constants are still the faster choice by 10-20 % (the 3-span continuous
    girder of 60 modes, its kernel calls per run: one vehicle 100-102 against 89-92 ms, the
    Sec. 5.3 train 1248-1286 against 1058-1072 ms).
    """

    name: str
    length: float
    H_g: float
    mass_per_length: float
    torsional_inertia_per_length: float
    EI_y: float
    EI_z: float
    GJ: float
    x: np.ndarray
    family: tuple[str, ...]
    omega: np.ndarray
    zeta: np.ndarray
    lumped_fraction: np.ndarray
    w: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    My: np.ndarray | None = None
    Mz: np.ndarray | None = None
    source: str = "TabulatedModes"
    runtime_shapes: bool = False

    def __post_init__(self) -> None:
        _validate(self, _Where(self.source))
        stack = np.stack([self.w, self.v, self.theta])
        cols = tuple((c, i) for c in range(3) for i in range(self.n_modes) if np.any(stack[c, :, i]))
        object.__setattr__(self, "_shape_cols", cols)  # the columns that are not identically zero
        object.__setattr__(self, "_shapes", PiecewiseCubic(self.x, np.column_stack([stack[c, :, i] for c, i in cols])))
        if self.My is not None:
            object.__setattr__(self, "_moments", PiecewiseCubic(self.x, np.hstack([self.My, self.Mz])))

    # ------------------------------------------------------------ evaluation
    @property
    def n_modes(self) -> int:
        return int(self.omega.size)

    def family_indices(self, family: str) -> np.ndarray:
        """Column indices of the modes of one family."""
        if family not in MODE_FAMILIES:
            raise ParameterError(f"mode family {family!r} is unknown; expected one of {MODE_FAMILIES}")
        return np.array([i for i, f in enumerate(self.family) if f == family], dtype=int)

    def _stacked_shapes(self, x: np.ndarray, nu: int) -> np.ndarray:
        """(3, len(x), n_modes): w, v, theta (or their nu-th derivative) at local x, unmasked."""
        vals = self._shapes.evaluate(NUMPY, x, self.length, self._shapes.data, (nu,))[nu]
        out = np.zeros((3, x.size, self.n_modes))
        for j, (c, i) in enumerate(self._shape_cols):
            out[c, :, i] = vals[:, j]
        return out

    def shapes(self, x: Any, nu: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(w, v, theta) of all modes at local ``x`` (or their ``nu``-th x-derivative,
        nu = 0, 1, 2, 3), each (len(x), n_modes); zero outside [0, length)."""
        if nu not in (0, 1, 2, 3):
            raise ParameterError(f"derivative order {nu!r}; expected 0, 1, 2 or 3")
        xx = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
        out = self._stacked_shapes(xx, nu) * ((xx >= 0.0) & (xx < self.length))[None, :, None]
        return out[0], out[1], out[2]

    def rail_shapes(self, x: Any, e_y: float, nu: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Vertical (down) and lateral (+y) motion per unit modal coordinate of the rail point
        at lateral position ``e_y``: ``w + e_y theta`` and ``v - H_g theta`` (Eq. 29 with the
        consistent torsion coupling)."""
        w, v, th = self.shapes(x, nu)
        return w + e_y * th, v - self.H_g * th

    def moments(self, x: Any) -> tuple[np.ndarray, np.ndarray]:
        """Vertical and lateral bending moment per unit modal coordinate (N/sqrt(kg)) at
        local ``x``, interpolated from the tabulated recovery."""
        if self.My is None:
            raise ParameterError(f"{self.source}: no bending-moment recovery (My_n, Mz_n) in these modes; expected "
                                 f"modes built with moments (the FE provider writes them)")
        xx = np.atleast_1d(np.asarray(x, dtype=float)).ravel()
        vals = self._moments.evaluate(NUMPY, xx, self.length, self._moments.data, (0,))[0]
        vals = vals * ((xx >= 0.0) & (xx < self.length))[:, None]
        return vals[:, :self.n_modes], vals[:, self.n_modes:]

    def modal_mass(self) -> np.ndarray:
        """integral (mu (w^2 + v^2) + I_theta theta^2) dx + lumped_fraction for every mode,
        exact on the cubic-spline interpolant (1 for mass-normalised modes)."""
        a, b = self.x[:-1], self.x[1:]
        pts = (0.5 * (b - a)[:, None] * (_GAUSS_T[None, :] + 1.0) + a[:, None]).ravel()
        wts = (0.5 * (b - a)[:, None] * _GAUSS_W[None, :]).ravel()
        w, v, th = self._stacked_shapes(pts, 0)
        dens = self.mass_per_length * (w ** 2 + v ** 2) + self.torsional_inertia_per_length * th ** 2
        return wts @ dens + self.lumped_fraction

    def check_mass_normalisation(self, mass_tol: float) -> None:
        """Raise ParameterError when a mode's modal mass differs from 1 by more than
        ``mass_tol`` (relative)."""
        if not (isinstance(mass_tol, (int, float)) and math.isfinite(mass_tol) and mass_tol > 0):
            raise ParameterError(f"mass_tol = {mass_tol!r}; expected a tolerance > 0")
        mm = self.modal_mass()
        bad = np.flatnonzero(np.abs(mm - 1.0) > mass_tol)
        if bad.size:
            n = int(bad[0])
            raise ParameterError(f"{self.source}: mode {n + 1} ({self.family[n]}): modal mass "
                                 f"{mm[n]:.9g} (integral of mu (w^2+v^2) + I_theta theta^2 plus lumped_fraction); "
                                 f"expected 1 within {mass_tol:g} (mass-normalised shapes)")

    def with_source(self, source: str) -> "TabulatedModes":
        """The same modes with another ``source`` label (used in messages)."""
        return TabulatedModes(**{**self._fields(), "source": source})

    def _fields(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    # ------------------------------------------------------------ mode-provider protocol
    def mode_specs(self, families: Sequence[str] = MODE_FAMILIES) -> tuple["ModeSpec", ...]:
        """The unit's modes of the asked families in file order: (family, omega, zeta,
        label), the label numbering the modes of a family from 1."""
        count: dict[str, int] = {}
        out = []
        for f, om, ze in zip(self.family, self.omega, self.zeta):
            count[f] = count.get(f, 0) + 1
            if f in families:
                out.append(ModeSpec(f, float(om), float(ze), count[f]))
        return tuple(out)

    def shape_data(self) -> np.ndarray:
        """Runtime data of the shapes: with ``runtime_shapes`` the piecewise-cubic
        coefficients of the not-a-knot splines of the columns of w, v, theta that are not
        identically zero (:class:`PiecewiseCubic`; the columns are in
        :meth:`structure_key`), otherwise empty (the coefficients are constants)."""
        return self._shapes.data.copy() if self.runtime_shapes else np.zeros(0)

    def section_shapes(self, ops: Any, xi: Any, length: Any, data: Any, specs: Sequence["ModeSpec"],
                       orders: Sequence[int]) -> dict[int, tuple[list, list, list]]:
        """Section shapes of ``specs`` (a subset of :meth:`mode_specs`) and their
        xi-derivatives of ``orders`` at local ``xi``, unmasked, as lists per component (the
        mode-provider protocol).  One evaluator for every back end: the splines of
        ``data`` (:meth:`shape_data`; when that is empty, this unit's own coefficients as
        constants) by :meth:`PiecewiseCubic.evaluate`, which
        locates each point's grid interval once for all modes and evaluates every mode's
        cubic and its derivatives from the interval's coefficients.  A column that is
        identically zero in the table is ``None`` (part of the structure, not of the data)."""
        idx = self._spec_columns(specs)
        if not self.runtime_shapes and (data.numel() if hasattr(data, "numel") else np.size(data)) == 0:
            data = self._shapes.data  # numeric: compiled in as constants
        col = {ci: j for j, ci in enumerate(self._shape_cols)}
        # only the columns of the asked modes (a family's modes: a third of the table)
        need = [col[(c, i)] for c in range(3) for i in idx if (c, i) in col]
        vals = self._shapes.evaluate(ops, ops.column(xi), length, data, tuple(orders), need)
        pos = {ci: k for k, ci in enumerate((c, i) for c in range(3) for i in idx if (c, i) in col)}

        def column(o: int, c: int, i: int) -> Any:
            k = pos.get((c, i))
            return None if k is None else vals[o][:, k]

        return {o: tuple([column(o, c, i) for i in idx] for c in range(3)) for o in orders}

    def _spec_columns(self, specs: Sequence["ModeSpec"]) -> list[int]:
        cols = {(sp.family, sp.label): j for j, sp in enumerate(self.mode_specs())}
        try:
            return [cols[(sp.family, sp.label)] for sp in specs]
        except KeyError as exc:
            raise ParameterError(f"{self.source}: mode {exc.args[0]!r} is not one of these modes; expected specs "
                                 f"from mode_specs()") from None

    def stiffness(self) -> dict[str, float]:
        """Section stiffnesses (N m^2) for moment and torque recovery."""
        return {"EI_y": self.EI_y, "EI_z": self.EI_z, "GJ": self.GJ}

    def content_key(self) -> tuple:
        """A value identity of these modes (equal for tables of the same content, whatever
        object holds them): every field but ``source``, arrays by a digest of their bits.
        Process-wide caches of responses key on it, since the dataclass compares by identity."""
        key = self.__dict__.get("_content_key")
        if key is None:
            h = hashlib.sha256()
            for name in self.__dataclass_fields__:
                v = getattr(self, name)
                if name == "source":
                    continue
                if isinstance(v, np.ndarray):
                    h.update(f"{name}:{v.dtype.str}:{v.shape}".encode())
                    h.update(np.ascontiguousarray(v).tobytes())
                else:
                    h.update(f"{name}={v!r};".encode())
            key = ("tabulated", h.hexdigest())
            object.__setattr__(self, "_content_key", key)
        return key

    def structure_key(self) -> tuple:
        """What the compiled shape code depends on: the grid size and kind (uniform or not),
        the mode list and the columns that are not identically zero; the shape values are
        runtime data (:meth:`shape_data`), so modes of the same structure share the code,
        unless they are compiled in (``runtime_shapes`` False: a hash of the coefficients)."""
        baked = None if self.runtime_shapes else hashlib.sha256(self._shapes.data.tobytes()).hexdigest()[:20]
        return ("tabulated", self.x.size, self._shapes.uniform, self.family, self._shape_cols, baked)

    # ------------------------------------------------------------ construction
    @classmethod
    def from_girder(cls, props: Any, n_x: int, name: str = "simple_span") -> "TabulatedModes":
        """Tabulated copy of the analytic simply supported span of a
        :class:`~maglev_ctrl.guideway.girder.GirderProperties` (its n_modes per family,
        ``n_x`` grid points including both supports)."""
        x = np.linspace(0.0, props.length, int(n_x))
        cols: dict[str, list[np.ndarray]] = {k: [] for k in SHAPES + MOMENTS}
        fam, om, ze = [], [], []
        zero = np.zeros_like(x)
        for f, key, stiff in (("vertical", "w", props.EI_y), ("lateral", "v", props.EI_z), ("torsion", "theta", 0.0)):
            n = props.n_modes(f)
            if n == 0:
                continue
            phi, _, d2 = props.shapes_local(np.minimum(x, np.nextafter(props.length, 0.0)), f, n)
            phi[-1], d2[-1] = 0.0, 0.0  # the shapes vanish at the far support (sin(n pi) = 0)
            for j in range(n):
                for k in SHAPES:
                    cols[k].append(phi[:, j] if k == key else zero)
                cols["My"].append(-stiff * d2[:, j] if key == "w" else zero)
                cols["Mz"].append(-stiff * d2[:, j] if key == "v" else zero)
            fam += [f] * n
            om.append(np.asarray(props.omega(f, np.arange(1, n + 1)), dtype=float))
            ze += [props.damping(f)] * n
        arr = {k: np.column_stack(v) for k, v in cols.items()}
        return cls(name=name, length=float(props.length), H_g=float(props.H_g),
                   mass_per_length=props.mass_per_length,
                   torsional_inertia_per_length=props.torsional_inertia_per_length, EI_y=props.EI_y,
                   EI_z=props.EI_z, GJ=props.GJ, x=x, family=tuple(fam),
                   omega=np.concatenate(om), zeta=np.array(ze), lumped_fraction=np.zeros(len(fam)), **arr,
                   source=f"analytic span '{name}'")


# ---------------------------------------------------------------------------- checks
def _finite_positive(where: str, name: str, value: Any, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    v = float(value) if ok else float("nan")
    if not (ok and math.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
        raise ParameterError(f"{where}: '{name}' = {value!r}; expected a finite number "
                             f"{'>= 0' if allow_zero else '> 0'} in {UNITS[name]}")
    return v


def _validate(m: TabulatedModes, at: _Where) -> None:
    """Every structural check of a set of tabulated modes (not the mass normalisation)."""
    src = at.source
    for name in ("length", "mass_per_length", "torsional_inertia_per_length", "EI_y", "EI_z", "GJ"):
        object.__setattr__(m, name, _finite_positive(src, name, getattr(m, name)))
    h = m.H_g
    if isinstance(h, bool) or not isinstance(h, (int, float, np.integer, np.floating)) or not math.isfinite(h):
        raise ParameterError(f"{src}: 'H_g' (height from the centroid to the reaction plate) = {h!r}; expected a "
                             f"finite number in m")
    object.__setattr__(m, "H_g", float(h))
    _validate_modes(m, at)
    _validate_grid(m, at)
    _validate_shapes(m, at)


def _validate_modes(m: TabulatedModes, at: _Where) -> None:
    fam = tuple(m.family)
    n = len(fam)
    if n == 0:
        raise ParameterError(f"{at.source}: no modes; expected at least one mode")
    for i, f in enumerate(fam):
        if f not in MODE_FAMILIES:
            raise ParameterError(f"{at.mode('family', i)}: value {f!r}; expected one of {MODE_FAMILIES}")
    object.__setattr__(m, "family", fam)
    for name in ("omega", "zeta", "lumped_fraction"):
        a = np.asarray(getattr(m, name), dtype=float)
        if a.shape != (n,):
            raise ParameterError(f"{at.source}: '{name}' has shape {a.shape}; expected ({n},), one per mode")
        object.__setattr__(m, name, a)
        for i, val in enumerate(a):
            if not math.isfinite(val):
                raise ParameterError(f"{at.mode(name, i)}: value {val!r}; expected a finite number")
    for i, val in enumerate(m.omega):
        if not val > 0:
            raise ParameterError(f"{at.mode('omega', i)}: value {val!r}; expected a natural frequency > 0 in rad/s")
    for i, val in enumerate(m.zeta):
        if not 0 <= val < 1:
            raise ParameterError(f"{at.mode('zeta', i)}: value {val!r}; expected a damping ratio in [0, 1)")
    for i, val in enumerate(m.lumped_fraction):
        if not 0 <= val < 1:
            raise ParameterError(f"{at.mode('lumped_fraction', i)}: value {val!r}; expected the share of the modal "
                                 f"mass carried off the girder, in [0, 1)")


def _validate_grid(m: TabulatedModes, at: _Where) -> None:
    x = np.asarray(m.x, dtype=float)
    if x.ndim != 1 or x.size < 4:
        raise ParameterError(f"{at.source}: 'x' has shape {x.shape}; expected at least 4 grid points")
    object.__setattr__(m, "x", x)
    for i, val in enumerate(x):
        if not math.isfinite(val):
            raise ParameterError(f"{at.cell('x', i)}: value {val!r}; expected a finite position in m")
    if x[0] != 0.0:
        raise ParameterError(f"{at.cell('x', 0)}: value {x[0]!r}; expected the first grid point at x = 0")
    steps = np.diff(x)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ParameterError(f"{at.cell('x', i)}: value {x[i]!r} after {x[i - 1]!r}; expected strictly increasing x")
    if abs(x[-1] - m.length) > 1e-9 * m.length:
        raise ParameterError(f"{at.cell('x', x.size - 1)}: value {x[-1]!r}; expected the last grid point at the "
                             f"unit length {m.length!r} m")


def _validate_shapes(m: TabulatedModes, at: _Where) -> None:
    shape = (m.x.size, len(m.family))
    moments_given = [k for k in MOMENTS if getattr(m, k) is not None]
    if len(moments_given) == 1:
        missing = MOMENTS[1 - MOMENTS.index(moments_given[0])]
        raise ParameterError(f"{at.source}: '{moments_given[0]}' given without '{missing}'; expected both bending "
                             f"moments or neither")
    for k in SHAPES + tuple(moments_given):
        a = np.asarray(getattr(m, k), dtype=float)
        if a.shape != shape:
            raise ParameterError(f"{at.source}: '{k}' has shape {a.shape}; expected {shape} (grid points, modes)")
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            i, n = (int(b) for b in bad[0])
            raise ParameterError(f"{at.cell(k, i, n)}: value {a[i, n]!r}; expected a finite number in {UNITS[k]}")
        object.__setattr__(m, k, a)


# ---------------------------------------------------------------------------- CSV
_MAGIC = "# maglev_ctrl mode file, format 1"
_HEADER_KEYS = (("name", None), ("length", "m"), ("H_g", "m"), ("mass_per_length", "kg/m"),
                ("torsional_inertia_per_length", "kg*m^2/m"), ("EI_y", "N*m^2"), ("EI_z", "N*m^2"),
                ("GJ", "N*m^2"), ("modes", None))
_MODE_HEADER = "# mode, family, omega [rad/s], zeta [-], lumped_fraction [-]"


def _num(v: float) -> str:
    return repr(float(v))


def write_modes_csv(modes: TabulatedModes, path: str | Path) -> Path:
    """Write ``modes`` as a CSV mode file (layout in the module docstring)."""
    path = Path(path)
    lines = [_MAGIC]
    vals = {"name": modes.name, "length": _num(modes.length), "H_g": _num(modes.H_g),
            "mass_per_length": _num(modes.mass_per_length),
            "torsional_inertia_per_length": _num(modes.torsional_inertia_per_length), "EI_y": _num(modes.EI_y),
            "EI_z": _num(modes.EI_z), "GJ": _num(modes.GJ), "modes": str(modes.n_modes)}
    for key, unit in _HEADER_KEYS:
        lines.append(f"# {key}{f' [{unit}]' if unit else ''} = {vals[key]}")
    lines.append(_MODE_HEADER)
    for n in range(modes.n_modes):
        lines.append(f"# {n + 1}, {modes.family[n]}, {_num(modes.omega[n])}, {_num(modes.zeta[n])}, "
                     f"{_num(modes.lumped_fraction[n])}")
    keys = SHAPES + (MOMENTS if modes.My is not None else ())
    cols = ["x [m]"] + [f"{k}_{n + 1} [{UNITS[k]}]" for n in range(modes.n_modes) for k in keys]
    lines.append(", ".join(cols))
    data = [modes.x[:, None]] + [getattr(modes, k)[:, n:n + 1] for n in range(modes.n_modes) for k in keys]
    table = np.hstack(data)
    lines += [", ".join(_num(v) for v in row) for row in table]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _parse_float(text: str, where: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ParameterError(f"{where}: value {text.strip()!r} is not a number; expected {what}") from None


def _read_header(lines: Sequence[str], src: str) -> tuple[dict[str, Any], int]:
    if not lines or lines[0].strip() != _MAGIC:
        first = lines[0].strip() if lines else ""
        raise ParameterError(f"{src}: line 1: {first!r}; expected {_MAGIC!r} (a maglev_ctrl mode file)")
    head: dict[str, Any] = {}
    for i, (key, unit) in enumerate(_HEADER_KEYS):
        ln = i + 2
        want = f"# {key}{f' [{unit}]' if unit else ''} = "
        text = lines[ln - 1] if ln - 1 < len(lines) else ""
        if not text.startswith(want):
            raise ParameterError(f"{src}: line {ln}: {text.strip()!r}; expected a header line '{want}<value>'"
                                 + (f" (unit {unit})" if unit else ""))
        raw = text[len(want):].strip()
        if key == "name":
            head[key] = raw
        elif key == "modes":
            if not raw.isdigit() or int(raw) < 1:
                raise ParameterError(f"{src}: line {ln}: modes = {raw!r}; expected a positive integer")
            head[key] = int(raw)
        else:
            head[key] = _parse_float(raw, f"{src}: line {ln}, '{key}'", f"a number in {unit}")
    return head, len(_HEADER_KEYS) + 2


def _read_mode_table(lines: Sequence[str], first: int, n: int, src: str) -> tuple[list[str], np.ndarray]:
    if first - 1 >= len(lines) or lines[first - 1].strip() != _MODE_HEADER:
        got = lines[first - 1].strip() if first - 1 < len(lines) else "end of file"
        raise ParameterError(f"{src}: line {first}: {got!r}; expected the mode table header {_MODE_HEADER!r}")
    fam, nums = [], []
    for j in range(n):
        ln = first + 1 + j
        text = lines[ln - 1] if ln - 1 < len(lines) else ""
        parts = [p.strip() for p in text.lstrip("#").split(",")] if text.startswith("#") else []
        if len(parts) != 5 or parts[0] != str(j + 1):
            raise ParameterError(f"{src}: line {ln}: {text.strip()!r}; expected '# {j + 1}, family, omega, zeta, "
                                 f"lumped_fraction' (mode {j + 1} of {n})")
        fam.append(parts[1])
        nums.append([_parse_float(p, f"{src}: line {ln}, {name}", "a number")
                     for p, name in zip(parts[2:], ("omega", "zeta", "lumped_fraction"))])
    return fam, np.array(nums, dtype=float).reshape(n, 3)


def _column_map(header: str, n: int, ln: int, src: str) -> tuple[dict[str, int], bool]:
    cols = [c.strip() for c in header.split(",")]
    index = {c: i for i, c in enumerate(cols)}
    if len(index) != len(cols):
        dup = next(c for c in cols if cols.count(c) > 1)
        raise ParameterError(f"{src}: line {ln}: column {dup!r} appears twice; expected each column once")
    with_moments = any(c.startswith("My_") for c in cols)
    keys = SHAPES + (MOMENTS if with_moments else ())
    wanted = ["x [m]"] + [f"{k}_{j + 1} [{UNITS[k]}]" for j in range(n) for k in keys]
    for c in wanted:
        if c not in index:
            raise ParameterError(f"{src}: line {ln}: column {c!r} is missing; expected the columns x, and "
                                 f"w_n, v_n, theta_n{', My_n, Mz_n' if with_moments else ''} for n = 1..{n} "
                                 f"with their units")
    extra = [c for c in cols if c not in set(wanted)]
    if extra:
        raise ParameterError(f"{src}: line {ln}: unexpected column {extra[0]!r}; expected only {wanted[:4]} ... "
                             f"for {n} modes")
    return index, with_moments


def read_modes_csv(path: str | Path, mass_tol: float) -> TabulatedModes:
    """Read and check a CSV mode file; ``mass_tol`` is the accepted relative deviation of
    each modal mass from 1 (e.g. 1e-3)."""
    path = Path(path)
    src = str(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise ParameterError(f"{src}: file not found; expected a mode file (.csv or .npz)") from None
    while lines and not lines[-1].strip():  # blank lines at the end carry nothing
        lines.pop()
    head, ln = _read_header(lines, src)
    n = head["modes"]
    fam, table = _read_mode_table(lines, ln, n, src)
    hdr_ln = ln + n + 1
    if hdr_ln - 1 >= len(lines):
        raise ParameterError(f"{src}: line {hdr_ln}: end of file; expected the shape table header 'x [m], w_1 ...'")
    index, with_moments = _column_map(lines[hdr_ln - 1], n, hdr_ln, src)
    rows = []
    for k, text in enumerate(lines[hdr_ln:]):
        parts = text.split(",")
        if len(parts) != len(index):
            raise ParameterError(f"{src}: line {hdr_ln + 1 + k}: {len(parts)} values; expected {len(index)} "
                                 f"(one per column)")
        rows.append([_parse_float(p, f"{src}: line {hdr_ln + 1 + k}, column {c!r}", "a number")
                     for p, c in zip(parts, index)])
    data = np.array(rows, dtype=float).reshape(len(rows), len(index))
    keys = SHAPES + (MOMENTS if with_moments else ())
    arr = {k: np.column_stack([data[:, index[f"{k}_{j + 1} [{UNITS[k]}]"]] for j in range(n)]) for k in keys}
    fields = dict(name=head["name"], length=head["length"], H_g=head["H_g"], mass_per_length=head["mass_per_length"],
                  torsional_inertia_per_length=head["torsional_inertia_per_length"], EI_y=head["EI_y"],
                  EI_z=head["EI_z"], GJ=head["GJ"], x=data[:, index["x [m]"]],
                  family=tuple(fam), omega=table[:, 0], zeta=table[:, 1], lumped_fraction=table[:, 2], **arr)
    return _checked(fields, _Where(src, hdr_ln + 1), mass_tol)


def _checked(fields: dict[str, Any], at: _Where, mass_tol: float) -> TabulatedModes:
    """Validate with file locations, then build and check the mass normalisation."""
    probe = object.__new__(TabulatedModes)
    for k, val in {**{"My": None, "Mz": None, "runtime_shapes": False}, **fields, "source": at.source}.items():
        object.__setattr__(probe, k, val)
    _validate(probe, at)
    modes = TabulatedModes(**{k: getattr(probe, k) for k in TabulatedModes.__dataclass_fields__})
    modes.check_mass_normalisation(mass_tol)
    return modes


# ---------------------------------------------------------------------------- NPZ
def write_modes_npz(modes: TabulatedModes, path: str | Path) -> Path:
    """Write ``modes`` as an NPZ mode file (layout in the module docstring)."""
    path = Path(path)
    arrays: dict[str, Any] = {
        "format": np.array(FORMAT_VERSION), "name": np.array(modes.name), "length": np.array(modes.length),
        "H_g": np.array(modes.H_g), "mass_per_length": np.array(modes.mass_per_length),
        "torsional_inertia_per_length": np.array(modes.torsional_inertia_per_length),
        "EI_y": np.array(modes.EI_y), "EI_z": np.array(modes.EI_z), "GJ": np.array(modes.GJ),
        "family": np.array(modes.family), "omega": modes.omega, "zeta": modes.zeta,
        "lumped_fraction": modes.lumped_fraction, "x": modes.x, "w": modes.w, "v": modes.v, "theta": modes.theta,
        "units": np.array(json.dumps(UNITS)),
    }
    if modes.My is not None:
        arrays.update(My=modes.My, Mz=modes.Mz)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


_NPZ_REQUIRED = ("format", "name", "length", "H_g", "mass_per_length", "torsional_inertia_per_length", "EI_y",
                 "EI_z", "GJ", "family",
                 "omega", "zeta", "lumped_fraction", "x", "w", "v", "theta", "units")


def read_modes_npz(path: str | Path, mass_tol: float) -> TabulatedModes:
    """Read and check an NPZ mode file (``mass_tol`` as in :func:`read_modes_csv`)."""
    path = Path(path)
    src = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arr = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ParameterError(f"{src}: file not found; expected a mode file (.csv or .npz)") from None
    except (ValueError, OSError) as exc:
        raise ParameterError(f"{src}: not a readable NPZ file ({exc}); expected an NPZ mode file") from None
    for k in _NPZ_REQUIRED:
        if k not in arr:
            raise ParameterError(f"{src}: array '{k}' is missing; expected the arrays {list(_NPZ_REQUIRED)}")
    if int(arr["format"]) != FORMAT_VERSION:
        raise ParameterError(f"{src}: array 'format' = {arr['format']!r}; expected {FORMAT_VERSION}")
    units = json.loads(str(arr["units"]))
    for k, u in UNITS.items():
        if k in units and units[k] != u:
            raise ParameterError(f"{src}: units['{k}'] = {units[k]!r}; expected {u!r} (SI)")
    fields = {k: arr[k] for k in ("x", "omega", "zeta", "lumped_fraction", "w", "v", "theta")}
    fields.update({k: arr[k][()].item() for k in ("length", "H_g", "mass_per_length",
                                                  "torsional_inertia_per_length", "EI_y", "EI_z", "GJ")})
    fields.update(name=str(arr["name"]), family=tuple(str(f) for f in arr["family"]),
                  My=arr.get("My"), Mz=arr.get("Mz"))
    return _checked(fields, _Where(src), mass_tol)


# ---------------------------------------------------------------------------- dispatch
def write_modes(modes: TabulatedModes, path: str | Path) -> Path:
    """Write a mode file; the suffix (.csv or .npz) selects the layout."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return write_modes_csv(modes, path)
    if suffix == ".npz":
        return write_modes_npz(modes, path)
    raise ParameterError(f"{path}: suffix {suffix!r}; expected .csv or .npz")


def read_modes(path: str | Path, mass_tol: float) -> TabulatedModes:
    """Read a mode file (.csv or .npz) with every check, before any run."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return read_modes_csv(path, mass_tol)
    if suffix == ".npz":
        return read_modes_npz(path, mass_tol)
    raise ParameterError(f"{path}: suffix {suffix!r}; expected .csv or .npz (a mode file)")

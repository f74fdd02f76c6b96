"""The guideway's modal model: one source for the girder modes of a layout.

A layout (:mod:`.layout`) is a sequence of rigid ground and flexible *units* (spans).  Each
flexible unit is a **mode provider**: it lists its modes (family, natural circular
frequency omega, damping ratio zeta) and evaluates their mass-normalised **section shapes**
along the unit, ``w(xi)`` (vertical deflection of the section, z down), ``v(xi)`` (lateral
deflection, +y) and ``theta(xi)`` (twist about x), with their first and second
xi-derivatives.  The simply supported analytic span (:class:`~.girder.GirderProperties`)
is one provider; a tabulated or FE-built one plugs in by implementing
:class:`ModeProvider`.

Everything the toolbox computes from the girder modes goes through :class:`ModalModel`:

* :meth:`ModalModel.shapes` evaluates the section shapes of every mode at global points,
  in NumPy (arrays) or in CasADi (symbols) from the same definition: the provider's
  ``section_shapes`` is written against a small namespace of operations (:data:`NUMPY`,
  :data:`CASADI`), so the compiled kernel runs the code the tests test;
* :func:`on_unit` is the one "which unit is this point on" rule (half-open
  ``[start, start + length)``; the kernel applies it at the step-middle position);
* :func:`rail_maps` turns section shapes into the motion of a rail point at lateral
  position ``e_y`` (``w + e_y theta`` vertically, ``v - H_g theta`` laterally, notes item 5)
  and, transposed, point forces into modal loads;
* :meth:`ModalModel.recovery_rows` recovers deflection, moment, acceleration at points;
* :meth:`ModalModel.static_coordinates` is the quasi-static response ``sum F phi / omega^2``;
* :func:`free_vibration` is the exact damped free vibration of modes, and
  :func:`free_vibration_steps` the same on a uniform time grid (a run's free phase).

The flat modal vector is ordered by family (:data:`FAMILIES` order), within a family unit by
unit, and within a unit in the provider's order.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

import numpy as np

from ..config.params import ParameterError

__all__ = [
    "FAMILIES", "ModeSpec", "Mode", "ModeProvider", "Ops", "NUMPY", "CASADI", "on_unit", "ModalModel",
    "rail_maps", "free_vibration", "free_vibration_steps", "QUANTITIES", "check_family", "SECTION_COMPONENT",
]

FAMILIES = ("vertical", "lateral", "torsion", "coupled")
# the section component (0: w, 1: v, 2: theta) in which a single-component family moves
SECTION_COMPONENT = {"vertical": 0, "lateral": 1, "torsion": 2}


def check_family(family: str, allowed: Sequence[str] = FAMILIES) -> str:
    """``family`` if it is one of ``allowed`` (default :data:`FAMILIES`), else a
    :class:`ParameterError`."""
    if family not in allowed:
        raise ParameterError(f"mode family {family!r} is unknown; expected one of {tuple(allowed)}")
    return family


# --------------------------------------------------------------------------- operations
@dataclass(frozen=True)
class Ops:
    """The operations a shape definition may use, for one numeric back end.

    ``sin``, ``cos``, ``sqrt``, ``exp``, ``floor`` elementwise, ``fmin``, ``fmax``
    elementwise of two operands; ``column(xi)`` turns a point list into the back end's
    column shape; ``hstack(columns, n_rows)`` stacks columns (one per mode) into an
    (n_points x n_modes) matrix, ``None`` standing for an identically zero column;
    ``scale_rows(M, col)`` and ``scale_cols(M, row)``; ``mtimes``.

    Table look-up, for shape definitions that read tables: ``interval(grid, x)`` the index
    k of the grid interval ``grid[k] <= x < grid[k+1]`` of every point (clipped to the first
    and last interval; ``grid`` ascending); ``take(data, start, count)`` for every point p
    the ``count`` consecutive entries ``data[start_p ...]`` as one row, an (n_points x
    count) matrix.  ``start`` must hold integers (as floats) with ``0 <= start_p <=
    len(data) - count`` (CasADi does not check it).  ``join(blocks)`` puts matrices of one
    row count side by side.

    ``pointwise(name, fn, x, args)``: ``fn(ops, x, *args)``, a list of (n_points x k_i)
    matrices computed row by row from the points ``x`` (written against the ``ops`` it is
    given), evaluated for every point.  NumPy calls ``fn`` once on the whole column.
    CasADi builds ``fn`` once as a compiled function of ONE point (MX: a table is then read
    in place through a pointer and the arithmetic on a row runs as loops over it, where SX
    would copy the row into scalars) and calls it once per distinct point (points that are
    the same expression share one call); a symbolic argument (runtime data) is an input of
    that function, a numeric one is compiled in as a constant.  ``name`` must identify what
    ``fn`` computes from arguments of the given shapes (the numeric arguments' values are
    added to it).  ``interval`` and ``take`` are pointwise functions of this kind in CasADi."""

    name: str
    sin: Callable
    cos: Callable
    sqrt: Callable
    exp: Callable
    floor: Callable
    fmin: Callable
    fmax: Callable
    column: Callable
    hstack: Callable
    scale_rows: Callable
    scale_cols: Callable
    mtimes: Callable
    interval: Callable
    take: Callable
    join: Callable
    pointwise: Callable


def _np_hstack(cols: Sequence[Any], n_rows: int) -> np.ndarray:
    out = np.zeros((n_rows, len(cols)))
    for j, c in enumerate(cols):
        if c is not None:
            out[:, j] = np.reshape(c, -1)
    return out


def _np_interval(grid: Any, x: Any) -> np.ndarray:
    grid = np.asarray(grid, dtype=float).reshape(-1)
    k = np.searchsorted(grid, np.asarray(x, dtype=float).reshape(-1), side="right") - 1
    return np.clip(k, 0, grid.size - 2).astype(float)


def _np_take(data: Any, start: Any, count: int) -> np.ndarray:
    data = np.ascontiguousarray(data, dtype=float).reshape(-1)
    first = np.asarray(start, dtype=float).reshape(-1).astype(np.intp)
    # rows of the overlapping windows data[i:i + count] (a view), picked by start
    return np.lib.stride_tricks.sliding_window_view(data, int(count))[first]


NUMPY = Ops("numpy", np.sin, np.cos, np.sqrt, np.exp, np.floor, np.fmin, np.fmax,
            column=lambda x: np.atleast_1d(np.asarray(x, dtype=float)).ravel(),
            hstack=_np_hstack,
            scale_rows=lambda M, c: np.asarray(c, float).reshape(-1, 1) * M,
            scale_cols=lambda M, r: M * np.asarray(r, float).reshape(1, -1),
            mtimes=lambda a, b: a @ b, interval=_np_interval, take=_np_take,
            join=lambda blocks: np.hstack(blocks), pointwise=lambda name, fn, x, args: list(fn(NUMPY, x, *args)))


def _casadi_ops() -> Ops:
    import casadi as ca

    def column(x):
        if not isinstance(x, (ca.SX, ca.MX, ca.DM)):
            x = ca.DM(np.atleast_1d(np.asarray(x, dtype=float)).reshape(-1, 1))
        if x.size2() != 1 and x.size1() == 1:
            x = x.T
        if x.size2() != 1:
            raise ParameterError(f"shape evaluation: x has shape {x.shape}; expected a scalar or a column")
        return x

    def hstack(cols, n_rows):
        kind = next((type(c) for c in cols if c is not None), ca.SX)
        if not cols:
            return kind(n_rows, 0)
        return ca.horzcat(*[kind(n_rows, 1) if c is None else c for c in cols])

    def scale_rows(M, c):
        return ca.mtimes(ca.diag(c), M)

    def scale_cols(M, r):
        return ca.mtimes(M, ca.diag(r))

    def interval(grid, x):
        return _pointwise("interval", lambda ops, xp, g: [ops.interval(g, xp)], column(x), (grid,))[0]

    def take(data, start, count):
        return _pointwise(f"take_{int(count)}", lambda ops, sp, d: [ops.take(d, sp, count)], column(start),
                          (data,))[0]

    def pointwise(name, fn, x, args):
        return _pointwise(name, fn, column(x), args)

    return Ops("casadi", ca.sin, ca.cos, ca.sqrt, ca.exp, ca.floor, ca.fmin, ca.fmax, column, hstack, scale_rows,
               scale_cols, ca.mtimes, interval, take, lambda blocks: ca.horzcat(*blocks), pointwise)


def _point_ops() -> Ops:
    """The operations inside a CasADi pointwise function: MX, one point (a 1 x 1 ``x``,
    rows 1 x n); ``take`` is a pointer into the table, not a copy."""
    import casadi as ca

    def take(data, start, count):
        return ca.reshape(data.get_nz(False, ca.Slice(0, int(count)), start), 1, int(count))

    def hstack(cols, n_rows):
        return ca.horzcat(*[ca.MX(n_rows, 1) if c is None else c for c in cols]) if cols else ca.MX(n_rows, 0)

    return Ops("casadi_point", ca.sin, ca.cos, ca.sqrt, ca.exp, ca.floor, ca.fmin, ca.fmax, lambda x: x, hstack,
               lambda M, c: c * M, lambda M, r: M * r, ca.mtimes,
               lambda grid, x: ca.low(grid, x, {"lookup_mode": "binary"}), take,
               lambda blocks: ca.horzcat(*blocks), lambda name, fn, x, args: list(fn(_POINT_OPS[0], x, *args)))


_POINTWISE: dict = {}
_POINT_OPS: list = []


def _pointwise(name: str, fn: Callable, points: Any, args: Sequence[Any]) -> list:
    """:meth:`Ops.pointwise` in CasADi: the MX function of one point (built once per name,
    argument shapes and numeric values), called once per distinct point of ``points``."""
    import casadi as ca

    if not _POINT_OPS:
        _POINT_OPS.append(_point_ops())
    numeric = [not isinstance(a, (ca.SX, ca.MX)) for a in args]
    values = [np.asarray(ca.DM(a) if isinstance(a, ca.DM) else a, dtype=float) if num else None
              for a, num in zip(args, numeric)]
    h = hashlib.sha256(name.encode())
    for a, v in zip(args, values):
        h.update(b"num" + v.tobytes() + str(v.shape).encode() if v is not None else f"sym{a.shape}".encode())
    key = h.hexdigest()[:16]
    if key not in _POINTWISE:
        p = ca.MX.sym("p")
        syms = [ca.MX.sym(f"a{i}", a.sparsity()) if v is None else None for i, (a, v) in enumerate(zip(args, values))]
        inner = [s if v is None else ca.MX(ca.DM(v) if v.ndim else ca.DM(float(v))) for v, s in zip(values, syms)]
        outs = fn(_POINT_OPS[0], p, *inner)
        _POINTWISE[key] = ca.Function(f"{name.split('_')[0]}_{key}", [p] + [s for s in syms if s is not None],
                                      list(outs), {"never_inline": True})
    fun = _POINTWISE[key]
    sym_args = [a for a, v in zip(args, values) if v is None]
    done: list[tuple[Any, Any]] = []
    rows = []
    for i in range(points.size1()):
        pt = points[i]
        hit = next((r for q, r in done if ca.is_equal(pt, q, 64)), None)
        if hit is None:
            hit = fun(pt, *sym_args)
            hit = list(hit) if isinstance(hit, (list, tuple)) else [hit]
            done.append((pt, hit))
        rows.append(hit)
    kind = type(points) if isinstance(points, (ca.SX, ca.MX)) else ca.SX
    return [ca.vertcat(*[r[j] for r in rows]) if rows else kind(0, fun.size2_out(j)) for j in range(fun.n_out())]


class _LazyCasadi:
    """:data:`CASADI` is built on first use, so importing the guideway does not load CasADi."""

    _ops: Ops | None = None

    def __getattr__(self, name: str) -> Any:
        if _LazyCasadi._ops is None:
            _LazyCasadi._ops = _casadi_ops()
        return getattr(_LazyCasadi._ops, name)


CASADI: Any = _LazyCasadi()


def on_unit(x: Any, start: Any, length: Any) -> Any:
    """THE span locator: 1 where ``start <= x < start + length`` (half-open), else 0.

    Written as ``xi = x - start; (xi >= 0) * (xi < length)`` so that it works unchanged on
    NumPy arrays (a 0/1 array) and on CasADi expressions (smooth on each unit, exactly zero
    off it)."""
    xi = x - start
    return (xi >= 0) * (xi < length)


# --------------------------------------------------------------------------- provider protocol
class ModeSpec(NamedTuple):
    """One mode of a provider: its family, omega (rad/s), zeta (-) and a label (e.g. n)."""

    family: str
    omega: float
    zeta: float
    label: int


class Mode(NamedTuple):
    """One girder mode of a layout (entry of :attr:`ModalModel.modes`)."""

    index: int  # position in the flat modal vector
    span: int  # unit (span) index, 0-based, counting flexible units only
    family: str
    n: int  # the provider's label (mode number for the analytic span)
    omega: float  # rad/s
    zeta: float  # damping ratio


@runtime_checkable
class ModeProvider(Protocol):
    """What a flexible unit of a layout supplies (see the module text).

    ``length`` m (the unit owns ``[start, start + length)`` of the layout); ``H_g`` m (girder
    centroid to reaction plate, the lateral lever of the twist);
    ``mode_specs(families)`` the unit's modes of the given families, in a fixed order;
    ``shape_data()`` a 1-D float array of the coefficients the shape definition reads
    (runtime data of the compiled kernel: changing it never recompiles);
    ``section_shapes(ops, xi, length, data, specs, orders)``: for local positions ``xi``
    (an ``ops.column``), the unit ``length`` and ``data`` (the array of ``shape_data``, or
    CasADi symbols of the same length), returns ``{order: (w, v, theta)}`` for each asked
    derivative order (0, 1, 2 in xi), each a list with one entry per mode of ``specs``
    (an expression shaped like ``xi``, or ``None`` when identically zero).  It must use
    only ``ops`` and arithmetic, and must not mask by position (the locator does);
    ``stiffness()`` ``{"EI_y", "EI_z", "GJ"}`` (N m^2) for moment and torque recovery;
    ``structure_key()`` a hashable value that identifies everything the shape code bakes
    into a compiled kernel (the analytic span: its mode counts).
    """

    length: float
    H_g: float

    def mode_specs(self, families: Sequence[str]) -> tuple[ModeSpec, ...]: ...

    def shape_data(self) -> np.ndarray: ...

    def section_shapes(self, ops: Ops, xi: Any, length: Any, data: Any, specs: Sequence[ModeSpec],
                       orders: Sequence[int]) -> dict[int, tuple[list, list, list]]: ...

    def stiffness(self) -> dict[str, float]: ...

    def structure_key(self) -> Any: ...


# --------------------------------------------------------------------------- recovery table
QUANTITIES = {
    # name: (section component, time derivative of q, space derivative, stiffness factor or None)
    "deflection": ("w", 0, 0, None),
    "velocity": ("w", 1, 0, None),
    "acceleration": ("w", 2, 0, None),
    "bending_moment": ("w", 0, 2, "-EI_y"),
    "lateral": ("v", 0, 0, None),
    "lateral_velocity": ("v", 1, 0, None),
    "lateral_acceleration": ("v", 2, 0, None),
    "lateral_moment": ("v", 0, 2, "-EI_z"),
    "twist": ("theta", 0, 0, None),
    "twist_velocity": ("theta", 1, 0, None),
    "twist_acceleration": ("theta", 2, 0, None),
    "torque": ("theta", 0, 1, "GJ"),
}
_COMPONENT = {"w": 0, "v": 1, "theta": 2}  # QUANTITIES' component names


# --------------------------------------------------------------------------- the model
class ModalModel:
    """The girder modes of a sequence of flexible units (spans) and their evaluation.

    ``units``: the providers, ``starts``: their start positions (m) in the layout,
    ``families``: the mode families kept (the 2D vehicle keeps ``vertical`` and
    ``coupled``: it cannot excite the others)."""

    def __init__(self, units: Sequence[ModeProvider], starts: Sequence[float], families: Sequence[str] = FAMILIES):
        self.units = tuple(units)
        self.starts = np.asarray(starts, dtype=float).reshape(-1)
        self.families = tuple(check_family(f) for f in families)
        if len(self.starts) != len(self.units):
            raise ParameterError(f"ModalModel: {len(self.units)} units but {len(self.starts)} start positions")
        self.lengths = np.array([float(u.length) for u in self.units])
        self.specs = tuple(u.mode_specs(self.families) for u in self.units)
        modes: list[Mode] = []
        self._flat: list[list[int]] = [[0] * len(s) for s in self.specs]  # unit -> local mode -> flat index
        for fam in FAMILIES:
            if fam not in self.families:
                continue
            for s, specs in enumerate(self.specs):
                for j, sp in enumerate(specs):
                    if sp.family == fam:
                        self._flat[s][j] = len(modes)
                        modes.append(Mode(len(modes), s, fam, int(sp.label), float(sp.omega), float(sp.zeta)))
        self.modes: tuple[Mode, ...] = tuple(modes)
        self.omegas = np.array([m.omega for m in modes])
        self.zetas = np.array([m.zeta for m in modes])
        self.data_sizes = tuple(int(np.size(u.shape_data())) for u in self.units)

    # ------------------------------------------------------------ bookkeeping
    @property
    def n_units(self) -> int:
        return len(self.units)

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    def family_slice(self, family: str) -> slice:
        """Slice of the flat modal vector that holds one family's modes."""
        idx = [m.index for m in self.modes if m.family == check_family(family)]
        return slice(idx[0], idx[-1] + 1) if idx else slice(0, 0)

    def unit_slice(self, unit: int, family: str) -> slice:
        """Slice of the flat vector holding one family's modes on one unit."""
        idx = [m.index for m in self.modes if m.span == unit and m.family == check_family(family)]
        return slice(idx[0], idx[-1] + 1) if idx else slice(0, 0)

    def structure_key(self) -> tuple:
        """Everything of the modal model that a compiled kernel bakes in (not runtime data)."""
        return (self.families, tuple((type(u).__name__, u.structure_key()) for u in self.units), self.data_sizes)

    def runtime_parameters(self) -> dict[str, np.ndarray]:
        """The runtime data of the modes: ``start``, ``length``, ``H_g`` (per unit),
        ``shape_data`` (the units' coefficients concatenated), ``omega``, ``zeta`` (per mode)."""
        data = [np.asarray(u.shape_data(), float).reshape(-1) for u in self.units]
        return {"start": self.starts.copy(), "length": self.lengths.copy(),
                "H_g": np.array([float(u.H_g) for u in self.units]),
                "shape_data": np.concatenate(data) if data else np.zeros(0),
                "omega": self.omegas.copy(), "zeta": self.zetas.copy()}

    def split_shape_data(self, flat: Any) -> list[Any]:
        """The per-unit pieces of a ``shape_data`` vector (NumPy or CasADi)."""
        out, i = [], 0
        for n in self.data_sizes:
            out.append(flat[i:i + n])
            i += n
        return out

    # ------------------------------------------------------------ evaluation
    def unit_shapes(self, ops: Ops, unit: int, xi: Any, orders: Sequence[int] = (0,), params: Mapping | None = None,
                    components: Sequence[int] = (0, 1, 2)) -> dict[int, tuple[Any, Any, Any]]:
        """Section shapes of every flat mode at local positions ``xi`` of one unit, unmasked:
        ``{order: (W, V, Theta)}``, each (n_points x n_modes); columns of other units are zero.
        ``components``: the section components asked (0: w, 1: v, 2: theta); the others are
        returned as zeros and the modes that move in none of the asked ones (a family of one
        component, :data:`SECTION_COMPONENT`) are not evaluated."""
        prm = self.runtime_parameters() if params is None else params
        xi = ops.column(xi)
        n_rows = int(xi.shape[0])
        want = tuple(components)
        sel = [j for j, sp in enumerate(self.specs[unit])  # coupled modes move in every component
               if sp.family not in SECTION_COMPONENT or SECTION_COMPONENT[sp.family] in want]
        res = self.units[unit].section_shapes(ops, xi, prm["length"][unit], self.split_shape_data(
            prm["shape_data"])[unit], [self.specs[unit][j] for j in sel], tuple(orders))
        out = {}
        for o in orders:
            comps = []
            for c, local in enumerate(res[o]):
                cols: list[Any] = [None] * self.n_modes
                for j, col in zip(sel, local):
                    if c in want and self._kept(unit, j):
                        cols[self._flat[unit][j]] = col
                comps.append(ops.hstack(cols, n_rows))
            out[o] = tuple(comps)
        return out

    def _kept(self, unit: int, j: int) -> bool:
        return self.specs[unit][j].family in self.families

    def shapes(self, ops: Ops, x: Any, orders: Sequence[int] = (0,), x_on: Any = None, params: Mapping | None = None
               ) -> dict[int, tuple[Any, Any, Any]]:
        """Section shapes of every flat mode at global points ``x``: ``{order: (W, V, Theta)}``
        each (n_points x n_modes).  A mode is zero where its unit does not hold the point;
        that is decided by :func:`on_unit` at ``x_on`` (default ``x``)."""
        prm = self.runtime_parameters() if params is None else params
        x = ops.column(x)
        x_on = x if x_on is None else ops.column(x_on)
        n_rows = int(x.shape[0])
        total = {o: [None, None, None] for o in orders}
        pieces = self.split_shape_data(prm["shape_data"])
        for s, unit in enumerate(self.units):
            if not self.specs[s]:
                continue
            on = on_unit(x_on, prm["start"][s], prm["length"][s])
            res = unit.section_shapes(ops, x - prm["start"][s], prm["length"][s], pieces[s], self.specs[s],
                                      tuple(orders))
            for o in orders:
                for c, local in enumerate(res[o]):
                    cols: list[Any] = [None] * self.n_modes
                    for j, col in enumerate(local):
                        if col is not None and self._kept(s, j):
                            cols[self._flat[s][j]] = col * on
                    M = ops.hstack(cols, n_rows)
                    total[o][c] = M if total[o][c] is None else total[o][c] + M
        zero = ops.hstack([None] * self.n_modes, n_rows)
        return {o: tuple(zero if M is None else M for M in total[o]) for o in orders}

    def mode_hg(self, params: Mapping | None = None) -> Any:
        """Per flat mode, the H_g of the unit that owns it (the lateral lever of its twist)."""
        prm = self.runtime_parameters() if params is None else params
        return [prm["H_g"][m.span] for m in self.modes]

    # ------------------------------------------------------------ responses
    def recovery_rows(self, unit: int, xi: Any, quantity: str) -> tuple[int, np.ndarray]:
        """Rows that turn a flat modal vector into a physical response at local positions
        ``xi`` (m, closed interval ``0..L``) of one unit: ``(time derivative of q needed,
        rows (n_x x n_modes))``.  Quantities: :data:`QUANTITIES`."""
        if quantity not in QUANTITIES:
            raise ParameterError(f"recover: quantity {quantity!r} is unknown; expected one of {list(QUANTITIES)}")
        comp, dt, dx, factor = QUANTITIES[quantity]
        rows = self.unit_shapes(NUMPY, unit, xi, (dx,))[dx][_COMPONENT[comp]]
        if factor is not None:
            k = self.units[unit].stiffness()
            rows = rows * (-k[factor[1:]] if factor.startswith("-") else k[factor])
        return dt, rows

    def static_coordinates(self, x: Any, forces: Any) -> np.ndarray:
        """Quasi-static flat modal vector ``q = sum_k F_k w(x_k) / omega^2`` for vertical point
        loads ``F_k`` (N, down +) on the girder axis at global positions ``x_k`` (Eq. 33
        without inertia and damping)."""
        x = NUMPY.column(x)
        return self.static_histories(x[None, :], np.broadcast_to(np.asarray(forces, float).reshape(-1), x.shape))[0]

    def static_histories(self, x: np.ndarray, forces: Any) -> np.ndarray:
        """:meth:`static_coordinates` at every time: ``x`` (n_t x n_loads) positions,
        ``forces`` (n_loads,) N; returns (n_t x n_modes)."""
        n_t, n_l = x.shape
        if self.n_modes == 0 or n_t == 0:
            return np.zeros((n_t, self.n_modes))
        W = self.shapes(NUMPY, x.reshape(-1))[0][0].reshape(n_t, n_l, self.n_modes)
        return (W * np.asarray(forces, float)[None, :, None]).sum(axis=1) / self.omegas ** 2

    def free_vibration(self, q0: np.ndarray, v0: np.ndarray, tau: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact damped free vibration of every mode from ``(q0, v0)``: ``q, q', q''`` after
        ``tau`` (scalar: vectors; an array of n times: (n_modes x n))."""
        tau = np.asarray(tau, float)
        if tau.ndim == 0:
            return free_vibration(q0, v0, self.omegas, self.zetas, tau)
        return free_vibration(q0[:, None], v0[:, None], self.omegas[:, None], self.zetas[:, None], tau[None, :])

    def free_steps(self, q0: np.ndarray, v0: np.ndarray, h: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`free_vibration` at the n times ``k h`` (k = 0 .. n - 1), by
        :func:`free_vibration_steps` (modes x n each)."""
        return free_vibration_steps(q0, v0, self.omegas, self.zetas, h, n)


def rail_maps(ops: Ops, W: Any, V: Any, Theta: Any, e_y: Any, mode_hg: Any, twist: bool = True) -> tuple[Any, Any]:
    """The motion of rail points from section shapes (notes item 5): vertical
    ``Z = W + e_y Theta`` and lateral ``Y = V - H_g Theta`` (rows: points at lateral
    positions ``e_y``; columns: modes, ``mode_hg`` the H_g of each mode's unit).  With
    ``twist=False`` the twist is left out (``Z = W``, ``Y = V``).  Transposed, the same maps
    give the modal loads of point forces: ``Q = Z^T F_z + Y^T F_y`` (Eq. 33)."""
    if not twist:
        return W, V
    return W + ops.scale_rows(Theta, e_y), V - ops.scale_cols(Theta, mode_hg)


def free_vibration(q0: Any, v0: Any, omega: Any, zeta: Any, tau: Any) -> tuple[Any, Any, Any]:
    """Exact under-damped free vibration ``q'' + 2 zeta omega q' + omega^2 q = 0`` from
    ``(q0, v0)`` at 0: ``(q, q', q'')`` at ``tau`` (broadcasting arrays)::

        q   = e (q0 cos(wd tau) + C2 sin(wd tau)),   e = exp(-a tau),  a = zeta omega,
        q'  = e ((wd C2 - a q0) cos(wd tau) - (a C2 + wd q0) sin(wd tau)),
        q'' = -2 a q' - omega^2 q,   wd = omega sqrt(1 - zeta^2),  C2 = (v0 + a q0) / wd.

    The operations run into a few arrays of the result's shape (a run's free phase is
    modes x steps, and every fresh array of that size costs its page faults)."""
    wd = omega * np.sqrt(1 - zeta ** 2)
    a = zeta * omega
    C2 = (v0 + a * q0) / wd
    shape = np.broadcast_shapes(*(np.shape(x) for x in (q0, v0, omega, zeta, tau)))
    e, cs, sn, work, q, v, acc = (np.empty(shape) for _ in range(7))
    np.exp(np.multiply(-a, tau, out=e), out=e)
    np.cos(np.multiply(wd, tau, out=sn), out=cs)
    np.sin(sn, out=sn)
    np.multiply(q0, cs, out=q)
    q += np.multiply(C2, sn, out=work)
    q *= e
    np.multiply(wd * C2 - a * q0, cs, out=v)
    v -= np.multiply(a * C2 + wd * q0, sn, out=work)
    v *= e
    np.multiply(-2 * a, v, out=acc)
    acc -= np.multiply(omega ** 2, q, out=work)
    return tuple(x[()] if x.ndim == 0 else x for x in (q, v, acc))  # scalar operands: NumPy scalars


FREE_BLOCK = 64  # steps of a block of :func:`free_vibration_steps` (exponentials: B + n / B per mode)


def free_vibration_steps(q0: np.ndarray, v0: np.ndarray, omega: np.ndarray, zeta: np.ndarray, h: float, n: int
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`free_vibration` of the modes (vectors ``q0, v0, omega, zeta``) at the n times
    ``tau_k = k h``: ``(q, q', q'')``, modes x n each.

    The same closed form with the complex exponent ``s = -a + i wd``: ``q = Re(c e^(s tau))``,
    ``q' = Re(s c e^(s tau))``, ``c = q0 - i C2``, and ``q'' = -2 a q' - omega^2 q``.  With
    ``k = j B + i`` (B = :data:`FREE_BLOCK`), ``e^(s k h) = e^(s j B h) e^(s i h)``: B + n / B
    complex exponentials per mode and one complex product per time, in place of an
    exponential, a cosine and a sine per time (each value a product of two exponentials
    of their own arguments, nothing carried from step to step: a few units of rounding of
    the closed form; for the base case's 30 modes over 1563 steps 0.47 against 1.1-1.5 ms)."""
    q0, v0, omega, zeta = (np.asarray(x, dtype=float) for x in (q0, v0, omega, zeta))
    m, n = len(omega), int(n)
    wd, a = omega * np.sqrt(1 - zeta ** 2), zeta * omega
    s = -a + 1j * wd
    B = max(1, min(FREE_BLOCK, n))
    nb = -(-n // B)
    P = np.exp(np.outer(s, np.arange(B) * h))[:, None, :]  # e^(s i h)
    A = (np.exp(np.outer(s, np.arange(nb) * (B * h))) * (q0 - 1j * (v0 + a * q0) / wd)[:, None])[:, :, None]
    q, im, work = (np.empty((m, nb, B)) for _ in range(3))
    np.multiply(A.real, P.real, out=q)
    q -= np.multiply(A.imag, P.imag, out=work)  # Re(c e^(s tau))
    np.multiply(A.real, P.imag, out=im)
    im += np.multiply(A.imag, P.real, out=work)  # Im(c e^(s tau))
    q, im = q.reshape(m, nb * B)[:, :n], im.reshape(m, nb * B)[:, :n]
    v = np.multiply(-a[:, None], q)
    v -= np.multiply(wd[:, None], im, out=im)  # Re(s c e^(s tau))
    acc = np.multiply(-2 * a[:, None], v)
    acc -= np.multiply((omega ** 2)[:, None], q, out=im)
    return q, v, acc

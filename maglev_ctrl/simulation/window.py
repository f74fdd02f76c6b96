"""Girder windows: the units a coupled segment integrates with the vehicles, and the free
RK4 steps of every other unit.

A coupled segment (:class:`~.timeline.Segment`) integrates its vehicles with the modes of a
window of consecutive units only (:class:`GirderWindow`: the sub-modal-model of those
units and where its modes sit in the layout's flat modal vector).  The compiled step of a
window depends on the window's structure (unit types and mode counts), not on where the
window lies or on how long the layout is: a 10-span layout of one span type runs the
code of a 2-span one.

The modes outside the window carry no load during the segment.  They take the same
classical RK4 steps as the compiled kernel would give them (:class:`FreeRK4`): for a mode
``q'' + 2 zeta omega q' + omega^2 q = 0`` one RK4 step of length h multiplies each
eigen-coordinate by ``R(h lambda)``, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``, with
``lambda = -zeta omega + i omega sqrt(1 - zeta^2)``; so a windowed run equals the run of
every mode in the kernel to rounding, step splits at support crossings included.

A window is at least :func:`window_floor` units wide: a layout of analytic simple spans
runs windows of two (:data:`WINDOW_FLOOR`), so that a vehicle that straddles a support and
one that sits on a single span run the same compiled code.  A layout of a single such span
then has a window of its span and a *phantom*: a copy of the span's provider placed
behind every vehicle's rearmost point at the start (vehicles only move forward), where no
point of a vehicle ever is (:data:`PHANTOM_CLEARANCE` behind it, not farther: the sine
shapes the kernel evaluates there, multiplied by 0, stay on libm's fast argument
reduction).  No point is on it, so its modes carry no load; they start at rest in every
segment and stay there exactly (the RK4 step of a mode at rest under no load is rest),
and they are not modes of the layout: :meth:`GirderWindow.to_window` and
:meth:`GirderWindow.from_window` move the layout's modes in and out of the window's
vector.  The compiled step of a 2-unit window holds the steps of its first unit alone
too (``CoupledModel(single_unit=True)``), which it runs when the runtime ``present`` flag
of the second unit is 0 (:meth:`GirderWindow.runtime_parameters`), so a phantom costs
nothing in the step; the right-hand side (the static state of a parked run, the linear
analyses) keeps it, at no load.  The base case, trains on one span and layouts of many
spans then share one compiled kernel.

Vehicle windows: in a window of identical units, each vehicle slot of the compiled step
evaluates the shapes of only ``J`` consecutive units of the window (its own window, chosen
at run time): :class:`SlotMaps` gathers those units' modal coordinates and data for every
slot by indices computed from the slot's first unit, held in the runtime parameters, and
scatters the slots' modal loads back by the same indices.  A train over many spans then
compiles the code of one vehicle over ``J`` units, mapped over the slots, whatever the
window's length.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from ..guideway.modal import ModalModel

__all__ = ["GirderWindow", "FreeRK4", "SlotMaps", "rk4_factor", "uniform_units", "window_floor",
           "WINDOW_FLOOR", "PHANTOM_CLEARANCE"]

WINDOW_FLOOR = 2  # units in a window of analytic simple spans at least (see the module text)
PHANTOM_CLEARANCE = 100.0  # m between a phantom unit's end and the rearmost point of every vehicle at t = 0


def rk4_factor(z: np.ndarray) -> np.ndarray:
    """The classical RK4 step's growth factor ``R(z)`` for ``z = h lambda`` (the stability
    polynomial of the scheme the compiled kernel runs)."""
    return 1 + z * (1 + z * (0.5 + z * (1 / 6 + z / 24)))


class GirderWindow:
    """Units ``first .. first + count - 1`` of ``modes``, padded with phantom units (see the
    module text) to ``width`` units, end to end up to ``phantom_end`` (m; no vehicle point
    ever at or behind it): the window's modal model ``sub``, the flat indices
    ``index`` of the layout's modes in it (in ``modes``), where they sit in ``sub``'s flat
    vector (``local``; the phantoms' modes are the other entries) and ``free``: all other
    modes of the layout."""

    def __init__(self, modes: ModalModel, first: int, count: int, width: int | None = None,
                 phantom_end: float = 0.0):
        width = count if width is None else int(width)
        if not (0 <= first and count >= 1 and first + count <= modes.n_units and width >= count):
            raise ValueError(f"girder window of units {first}..{first + count - 1} ({width} wide); the layout has "
                             f"{modes.n_units} units")
        self.first, self.count, self.width = int(first), int(count), width
        units = range(self.first, self.first + self.count)
        pad = width - count
        # a window of every unit (one span, or a train on its only span) is the layout's model itself
        self.sub = modes if (self.first, self.count, pad) == (0, modes.n_units, 0) else \
            _window_model([modes.units[u] for u in units] + [modes.units[units[-1]]] * pad,
                          list(modes.starts[self.first:self.first + self.count])
                          + [phantom_end - (pad - k) * modes.lengths[units[-1]] for k in range(pad)], modes.families)
        # both flat vectors are ordered by family, then unit, then the provider's order, so
        # the window's modes are the layout's modes on its units, in index order
        self.index = np.array([m.index for m in modes.modes if m.span in units], dtype=int)
        self.local = np.array([m.index for m in self.sub.modes if m.span < self.count], dtype=int)
        mine = [(m.span - self.first, m.family, m.n, m.omega) for m in (modes.modes[i] for i in self.index)]
        if mine != [(m.span, m.family, m.n, m.omega) for m in (self.sub.modes[i] for i in self.local)]:
            raise RuntimeError("internal error: the window's modes are not the layout's modes on its units")
        self.padded = pad > 0
        self.free = np.setdiff1d(np.arange(modes.n_modes), self.index)
        self.free_steps = FreeRK4(modes.omegas[self.free], modes.zetas[self.free])

    def runtime_parameters(self) -> dict[str, np.ndarray]:
        """The runtime data of the window's modes (``sub``'s) and ``present``: per unit 1,
        0 for a phantom (the compiled step then runs its first unit alone)."""
        present = np.r_[np.ones(self.count), np.zeros(self.width - self.count)]
        return dict(self.sub.runtime_parameters(), present=present)

    def to_window(self, v: np.ndarray) -> np.ndarray:
        """The window's modal vector of a layout modal vector ``v`` (the phantoms' modes 0)."""
        if not self.padded:
            return v[self.index]
        out = np.zeros(self.sub.n_modes)
        out[self.local] = v[self.index]
        return out

    def from_window(self, w: np.ndarray) -> np.ndarray:
        """The layout's modes (``index``) of a window vector, or of the rows of a window
        array (modes x steps)."""
        return w[self.local] if self.padded else w

    def pair_from_window(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`from_window` of both halves of a stacked pair ``[a; b]`` of window
        vectors or arrays (``q`` and ``q'`` of a state, ``q`` and ``q''`` of a record)."""
        nw = w.shape[0] // 2
        return self.from_window(w[:nw]), self.from_window(w[nw:])

    def structure_key(self) -> tuple:
        """What a compiled kernel of this window bakes in (the sub-model's structure)."""
        return self.sub.structure_key()

    def selection(self, vehicle_first: tuple[int, ...], slots: int, J: int) -> np.ndarray:
        """The first unit (within the window) of each of the ``slots`` slots of
        :class:`SlotMaps`: slot s (the s-th vehicle of the segment) sees the units
        ``vehicle_first[s] .. + J - 1`` (global numbers) of the window; empty slots see its
        first J units."""
        first = np.zeros(slots)
        for s, f in enumerate(vehicle_first[:slots]):
            first[s] = f - self.first
            if not 0 <= first[s] <= self.count - J:
                raise RuntimeError(f"internal error: slot {s} sees units {f}..{f + J - 1}, outside the window "
                                   f"{self.first}..{self.first + self.count - 1}")
        return first


_MODELS: OrderedDict = OrderedDict()  # (units, starts, families) -> a window's modal model, most recent last
MODELS_CACHE_SIZE = 16
_MODELS_LOCK = threading.Lock()


def _window_model(units: list, starts: list, families: tuple) -> ModalModel:
    """The modal model of a window's units, shared by the runs of a process that have the
    same units (by value) at the same positions."""
    key = (tuple(units), tuple(float(s) for s in starts), tuple(families))
    try:
        hash(key)
    except TypeError:  # a provider that is not hashable by value
        return ModalModel(units, starts, families)
    with _MODELS_LOCK:  # runs in threads of one process share it
        if key not in _MODELS:
            _MODELS[key] = ModalModel(units, starts, families)
            while len(_MODELS) > MODELS_CACHE_SIZE:
                _MODELS.popitem(last=False)
        _MODELS.move_to_end(key)
        return _MODELS[key]


def window_floor(modes: ModalModel) -> int:
    """The fewest units of a coupled segment's window on the layout of ``modes``:
    :data:`WINDOW_FLOOR` when every unit is an analytic simple span (a provider with a true
    ``shares_window_code``), else 1 (tabulated and finite-element units, whose modes are
    many and their shapes costly, are not paired with a phantom)."""
    pair = modes.n_units > 0 and all(getattr(u, "shares_window_code", False) for u in modes.units)
    return WINDOW_FLOOR if pair else 1


def uniform_units(modes: ModalModel) -> bool:
    """True when every unit of ``modes`` has the same provider type, structure and data
    size (a vehicle slot may then read any of them through :class:`SlotMaps`)."""
    keys = {(type(u).__name__, u.structure_key(), n) for u, n in zip(modes.units, modes.data_sizes)}
    return len(keys) == 1


class SlotMaps:
    """Gather and scatter between the modes of a window of ``K`` identical units and the
    ``J``-unit windows of ``Nv`` vehicle slots (CasADi MX), selected by ``first``, the
    runtime first unit (within the window, ``0 .. K - J``) of each slot
    (:meth:`GirderWindow.selection`).

    Both flat modal vectors are ordered by family, then unit, then the provider's order, so
    entry ``(f, j, i)`` of a slot's local vector (family ``f``, its unit ``j``, mode ``i``)
    is entry ``start_f + (first + j) n_f + i`` of the window's: one index matrix (local
    entries x slots) per step, an indexed read for the gather and an indexed add, its
    transpose, for the scatter.  (Products with 0/1 selection matrices gave the same
    numbers, but cost ``K`` multiply-adds per gathered value: half the step of the Sec. 5.3
    train over 10 spans.)"""

    def __init__(self, modes: ModalModel, J: int, n_slots: int, first):
        import casadi as ca

        self.K, self.J, self.Nv = modes.n_units, int(J), int(n_slots)
        self.n_modes = modes.n_modes
        base, stride = [], []  # local entry -> window entry at first = 0, and its step per unit
        for fam in modes.families:
            sl = modes.family_slice(fam)
            nf = (sl.stop - sl.start) // self.K
            for j in range(self.J):
                base += [sl.start + j * nf + i for i in range(nf)]
                stride += [nf] * nf
        self.data_size = modes.data_sizes[0] if modes.data_sizes else 0
        first = ca.reshape(first, 1, self.Nv)
        self.idx = self._indices(base, stride, first)
        self.unit_idx = self._indices(list(range(self.J)), [1] * self.J, first)
        ds = self.data_size
        self.data_idx = self._indices([j * ds + r for j in range(self.J) for r in range(ds)], [ds] * (ds * self.J),
                                      first)

    @staticmethod
    def _indices(base, stride, first):
        """``base + stride first`` per slot (columns), vectorised (MX, integer values)."""
        import casadi as ca

        if not base:
            return ca.MX(0, 1)
        return ca.vec(ca.mtimes(ca.DM(stride), first) + ca.repmat(ca.DM(base), 1, first.size2()))

    def gather(self, v):
        """Window vector (n_modes x 1) -> the slots' local vectors (n_local x Nv)."""
        import casadi as ca

        return ca.reshape(v[self.idx], self.idx.numel() // self.Nv, self.Nv)

    def scatter(self, Q):
        """The slots' local loads (n_local x Nv) -> their sum on the window's modes: the
        transpose of :meth:`gather` (an indexed add, slot after slot)."""
        import casadi as ca

        v = ca.MX.sym("v", self.n_modes)
        return ca.jtimes(v[self.idx], v, ca.vec(Q), True)

    def unit_data(self, V, start, length, H_g, shape_data):
        """Per slot (columns) ``[V, start, length, H_g, shape_data]`` of its own units."""
        import casadi as ca

        cols = [ca.reshape(x[self.unit_idx], self.J, self.Nv) for x in (start, length, H_g)]
        sd = ca.reshape(shape_data[self.data_idx], self.data_size * self.J, self.Nv) if self.data_size else \
            ca.MX(0, self.Nv)
        return ca.vertcat(ca.repmat(V, 1, self.Nv), *cols, sd)


class FreeRK4:
    """Classical RK4 steps of unloaded damped modes (under-damped: ``0 <= zeta < 1``),
    computed in their eigen-coordinates (see the module text)."""

    def __init__(self, omega: np.ndarray, zeta: np.ndarray):
        omega, zeta = np.asarray(omega, float), np.asarray(zeta, float)
        if np.any(zeta >= 1) or np.any(zeta < 0):
            raise ValueError(f"free RK4 steps: damping ratios {zeta[(zeta >= 1) | (zeta < 0)]}; expected "
                             f"0 <= zeta < 1 (under-damped modes)")
        self.omega, self.zeta = omega, zeta
        self.lam = -zeta * omega + 1j * omega * np.sqrt(1 - zeta ** 2)

    def run(self, q: np.ndarray, qd: np.ndarray, hs: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Steps of lengths ``hs`` from ``(q, q')``: ``(q_end, q'_end, Q, QDD)`` with ``Q``,
        ``QDD`` (modes x steps) the displacement and acceleration at the start of each step
        (as the kernel records them)."""
        lam = self.lam[:, None]
        z0 = (qd - np.conj(self.lam) * q) / (2j * self.lam.imag)  # q = 2 Re z, q' = 2 Re(lambda z)
        Z = z0[:, None] * np.cumprod(rk4_factor(lam * np.asarray(hs, float)[None, :]), axis=1)
        Zs = np.hstack([z0[:, None], Z[:, :-1]])
        Q, QD = 2 * Zs.real, 2 * (lam * Zs).real
        QDD = -2 * (self.zeta * self.omega)[:, None] * QD - (self.omega ** 2)[:, None] * Q
        return 2 * Z[:, -1].real, 2 * (self.lam * Z[:, -1]).real, Q, QDD

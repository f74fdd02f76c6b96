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

Vehicle windows: in a window of identical units, each vehicle slot of the compiled step
evaluates the shapes of only ``J`` consecutive units of the window (its own window, chosen
at run time): :class:`SlotMaps` gathers those units' modal coordinates and data for every
slot with 0/1 selection matrices held in the runtime parameters, and scatters the slots'
modal loads back.  A train over many spans then compiles the code of one vehicle over
``J`` units, mapped over the slots, whatever the window's length.
"""

from __future__ import annotations

import numpy as np

from ..guideway.modal import ModalModel

__all__ = ["GirderWindow", "FreeRK4", "SlotMaps", "rk4_factor", "uniform_units"]


def rk4_factor(z: np.ndarray) -> np.ndarray:
    """The classical RK4 step's growth factor ``R(z)`` for ``z = h lambda`` (the stability
    polynomial of the scheme the compiled kernel runs)."""
    return 1 + z * (1 + z * (0.5 + z * (1 / 6 + z / 24)))


class GirderWindow:
    """Units ``first .. first + count - 1`` of ``modes``: their sub-modal-model ``sub`` and
    the flat indices ``index`` of its modes in ``modes`` (``free``: all other modes)."""

    def __init__(self, modes: ModalModel, first: int, count: int):
        if not (0 <= first and count >= 1 and first + count <= modes.n_units):
            raise ValueError(f"girder window of units {first}..{first + count - 1}; the layout has "
                             f"{modes.n_units} units")
        self.first, self.count = int(first), int(count)
        units = range(self.first, self.first + self.count)
        # a window of every unit (one span, or a train on its only span) is the layout's model itself
        self.sub = modes if (self.first, self.count) == (0, modes.n_units) else \
            ModalModel([modes.units[u] for u in units], modes.starts[self.first:self.first + self.count],
                       modes.families)
        # both flat vectors are ordered by family, then unit, then the provider's order, so
        # the window's modes are the layout's modes on its units, in index order
        self.index = np.array([m.index for m in modes.modes if m.span in units], dtype=int)
        mine = [(m.span - self.first, m.family, m.n, m.omega) for m in (modes.modes[i] for i in self.index)]
        if mine != [(m.span, m.family, m.n, m.omega) for m in self.sub.modes]:
            raise RuntimeError("internal error: the window's modes are not the layout's modes on its units")
        self.free = np.setdiff1d(np.arange(modes.n_modes), self.index)
        self.free_steps = FreeRK4(modes.omegas[self.free], modes.zetas[self.free])

    def structure_key(self) -> tuple:
        """What a compiled kernel of this window bakes in (the sub-model's structure)."""
        return self.sub.structure_key()

    def selection(self, vehicle_first: tuple[int, ...], slots: int, J: int) -> np.ndarray:
        """The 0/1 selection ``(slots, J, count)`` of :class:`SlotMaps`: slot s (the s-th
        vehicle of the segment) sees the units ``vehicle_first[s] ..`` (global numbers) of
        the window; empty slots see its first J units."""
        sel = np.zeros((slots, J, self.count))
        for s in range(slots):
            first = vehicle_first[s] - self.first if s < len(vehicle_first) else 0
            sel[s, np.arange(J), first + np.arange(J)] = 1.0
        return sel


def uniform_units(modes: ModalModel) -> bool:
    """True when every unit of ``modes`` has the same provider type, structure and data
    size (a vehicle slot may then read any of them through :class:`SlotMaps`)."""
    keys = {(type(u).__name__, u.structure_key(), n) for u, n in zip(modes.units, modes.data_sizes)}
    return len(keys) == 1


class SlotMaps:
    """Gather and scatter between the modes of a window of ``K`` identical units and the
    ``J``-unit windows of ``Nv`` vehicle slots (CasADi MX), selected by ``select``, the
    runtime 0/1 matrix ``(Nv, J, K)`` flattened row-major (:meth:`GirderWindow.selection`).

    Both flat modal vectors are ordered by family, then unit, then the provider's order, so
    each family's block is an (n_f x units) matrix and selecting units is a product with
    the selection matrix."""

    def __init__(self, modes: ModalModel, J: int, n_slots: int, select):
        import casadi as ca

        self.K, self.J, self.Nv = modes.n_units, int(J), int(n_slots)
        self.blocks = []  # per family present: (slice in the window's vector, modes per unit)
        for fam in modes.families:
            sl = modes.family_slice(fam)
            if sl.stop > sl.start:
                self.blocks.append((sl, (sl.stop - sl.start) // self.K))
        self.data_size = modes.data_sizes[0] if modes.data_sizes else 0
        self.SEL = ca.reshape(select, self.K, self.Nv * self.J).T  # row s J + j: slot s, its unit j

    def gather(self, v):
        """Window vector (n_modes x 1) -> the slots' local vectors (n_local x Nv)."""
        import casadi as ca

        out = [ca.reshape(ca.mtimes(ca.reshape(v[sl], nf, self.K), self.SEL.T), nf * self.J, self.Nv)
               for sl, nf in self.blocks]
        return ca.vertcat(*out)

    def scatter(self, Q):
        """The slots' local loads (n_local x Nv) -> their sum on the window's modes."""
        import casadi as ca

        out, row = [], 0
        for _, nf in self.blocks:
            R = ca.reshape(Q[row:row + nf * self.J, :], nf, self.J * self.Nv)
            out.append(ca.vec(ca.mtimes(R, self.SEL)))
            row += nf * self.J
        return ca.vertcat(*out)

    def unit_data(self, V, start, length, H_g, shape_data):
        """Per slot (columns) ``[V, start, length, H_g, shape_data]`` of its own units."""
        import casadi as ca

        cols = [ca.reshape(ca.mtimes(self.SEL, x), self.J, self.Nv) for x in (start, length, H_g)]
        D = ca.reshape(shape_data, self.data_size, self.K)
        sd = ca.reshape(ca.mtimes(D, self.SEL.T), self.data_size * self.J, self.Nv)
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

"""Girder outputs of a run: responses at the recorded points of every span, and the
quasi-static reference under the moving static magnet loads (same modes).

Channel names ``span<s>.<point>.<quantity>``: point ``mid``, ``quarter`` or ``x0.30``
(fraction of the span), quantities ``deflection``, ``acceleration``, ``bending_moment``
(and, with lateral and torsional modes, ``lateral``, ``lateral_acceleration``, ``twist``,
``twist_acceleration``), ``static_deflection``, ``static_bending_moment``.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import Any, Sequence

import numpy as np

from ..guideway.layout import Layout
from ..guideway.modal import SECTION_COMPONENT, ModalModel, on_unit
from ..vehicle.interface import VehicleInterface
from .channels import GIRDER_QUANTITIES, point_label
from .timeline import Timeline

__all__ = ["GirderOutputs", "SharedCache"]

# recorded modal quantities (the registry's, without the quasi-static reference), by the mode
# families that make them non-zero: a coupled mode contributes to every quantity
_GROUPS = tuple(((family, "coupled"), tuple(q for q in GIRDER_QUANTITIES[family] if not q.startswith("static_")))
                for family in ("vertical", "lateral", "torsion"))


class SharedCache:
    """A process-wide least-recently-used store of computed values by content key, holding
    at most ``capacity`` units of ``size(value)`` (thread-safe)."""

    def __init__(self, capacity: float, size=lambda value: 1):
        self.capacity, self.size = capacity, size
        self._items: "OrderedDict[tuple, Any]" = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple | None) -> Any:
        if key is None:
            return None
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: tuple | None, value: Any) -> None:
        if key is None or self.size(value) > self.capacity / 4:  # nothing that would crowd out the rest
            return
        with self._lock:
            self._items[key] = value
            while sum(self.size(v) for v in self._items.values()) > self.capacity:
                self._items.popitem(last=False)


# The recovery rows of the girder points, shared by the runs of a process on the same units:
# key = the providers themselves (equal by value, e.g. the analytic span's frozen
# properties or a table's content_key(), or by identity), their start positions, the mode
# families and the points, so different units or points can never meet stale rows.
RECOVERY_CACHE_SIZE = 8
_RECOVERY = SharedCache(RECOVERY_CACHE_SIZE)
# The quasi-static reference histories, shared the same way (key: the recovery key, the times,
# segments, vehicle positions, speed and magnet loads); at most this many bytes are kept.
STATIC_CACHE_BYTES = 64 << 20
_STATIC = SharedCache(STATIC_CACHE_BYTES, lambda out: sum(v.nbytes for v in out.values()))


class GirderOutputs:
    """The girder channels of a run on ``layout`` with the modes ``modes``."""

    def __init__(self, layout: Layout | None, modes: ModalModel | None, fractions: Sequence[float],
                 twist_base: float = 3.0):
        self.layout, self.modes = layout, modes
        self.fractions = tuple(fractions)
        self.twist_base = float(twist_base)
        self._rows: dict | None = None

    def check_points(self) -> list[tuple[int, str, float, tuple[str, ...]]]:
        """``(unit, label, local position, quantities)`` of the design-code check points: the
        middle ``c<j>`` of every span j between bearing lines (deflection, acceleration) and,
        with torsion, the twist pairs ``twist_base`` apart at both ends of every span
        (``t<j>a``/``t<j>b`` from its start, ``t<j>c``/``t<j>d`` to its end)."""
        if self.modes is None:
            return []
        twist = bool({m.family for m in self.modes.modes} & {"torsion", "coupled"})
        out = []
        for s, lengths in enumerate(self.layout.unit_span_lengths):
            a = 0.0
            for j, L in enumerate(lengths, start=1):
                out.append((s, f"c{j}", a + 0.5 * L, ("deflection", "acceleration")))
                if twist and self.twist_base < L:
                    for lab, xi in (("a", a), ("b", a + self.twist_base), ("c", a + L - self.twist_base),
                                    ("d", a + L)):
                        out.append((s, f"t{j}{lab}", xi, ("twist",)))
                a += L
        return out

    def points(self) -> list[tuple[int, float, float]]:
        """``(span, fraction, local position)`` of every recorded point."""
        if self.modes is None:
            return []
        return [(s, f, float(self.layout.span_starts[s] + f * unit.length) - float(self.layout.span_starts[s]))
                for s, unit in enumerate(self.layout.spans) for f in self.fractions]

    def _recovery(self) -> dict[tuple[int, str], tuple[int, dict[float, np.ndarray]]]:
        """``{(unit, quantity): (time derivative, {local position: row})}`` of every recorded
        and check point, computed once per process for the same units, positions and
        points (:data:`RECOVERY_CACHE_SIZE`), one :meth:`~.ModalModel.recovery_rows` call per
        unit and quantity for all its points."""
        if self._rows is None:
            key = self._key()
            self._rows = _RECOVERY.get(key)
            if self._rows is None:
                self._rows = self._recovery_rows()
                _RECOVERY.put(key, self._rows)
        return self._rows

    def _key(self) -> tuple | None:
        """What the girder points' responses depend on: the providers themselves (by their
        ``content_key()`` where they have one: tabulated modes rebuilt for every run are then
        the same key), their start positions, the mode families and the points (None when a
        provider cannot be a key)."""
        units = tuple(u.content_key() if hasattr(u, "content_key") else u for u in self.modes.units)
        key = (units, tuple(self.modes.starts), self.modes.families, tuple(self.points()),
               tuple(self.check_points()))
        try:
            hash(key)
        except TypeError:  # a provider without value identity: not shared
            return None
        return key

    def _recovery_rows(self) -> dict[tuple[int, str], tuple[int, dict[float, np.ndarray]]]:
        present = {m.family for m in self.modes.modes}
        recorded = [qn for families, quantities in _GROUPS if present.intersection(families) for qn in quantities]
        asked: dict[tuple[int, str], list[float]] = {}
        for s, _, xi in self.points():
            for qn in dict.fromkeys(recorded + ["deflection", "bending_moment"]):  # and the static ones
                asked.setdefault((s, qn), []).append(xi)
        for s, _, xi, quantities in self.check_points():
            for qn in quantities:
                asked.setdefault((s, qn), []).append(xi)
        out = {}
        for (s, qn), xis in asked.items():
            xis = list(dict.fromkeys(xis))
            dt, rows = self.modes.recovery_rows(s, xis, qn)
            rows.setflags(write=False)  # shared by the runs of a process
            out[(s, qn)] = (dt, dict(zip(xis, rows)))
        return out

    def _row(self, s: int, xi: float, quantity: str) -> tuple[int, np.ndarray]:
        dt, rows = self._recovery()[(s, quantity)]
        return dt, rows[xi]

    def maps(self) -> dict[str, tuple[str, np.ndarray]]:
        """``{channel: (source, row)}``: the row turns the flat ``q`` (source ``"q"``) or
        ``q''`` (``"qdd"``) into the channel."""
        out: dict[str, tuple[str, np.ndarray]] = {}
        if self.modes is None:
            return out
        present = {m.family for m in self.modes.modes}
        for s, f, xi in self.points():
            base = f"span{s + 1}.{point_label(f)}."
            for families, quantities in _GROUPS:
                if not present.intersection(families):
                    continue
                for qn in quantities:
                    dt, row = self._row(s, xi, qn)
                    out[base + qn] = ("qdd" if dt == 2 else "q", row)
        for s, label, xi, quantities in self.check_points():
            for qn in quantities:
                dt, row = self._row(s, xi, qn)
                out[f"span{s + 1}.{label}.{qn}"] = ("qdd" if dt == 2 else "q", row)
        return out

    def static(self, t: np.ndarray, timeline: Timeline, iface: VehicleInterface) -> dict[str, np.ndarray]:
        """Quasi-static deflection and moment histories at the recorded points at times t
        (zero outside the coupled segments: no magnet is then on a span).  Unit by unit: a
        point's response reads only its unit's modes, and a load only while it is on that
        unit (:func:`_static_coordinates`).  Computed once per process for the same girder
        points, times, segments, train and magnet loads (:data:`STATIC_CACHE_BYTES`: a
        sweep over controller gains, a re-run); the arrays returned are the caller's own."""
        if self.modes is None:
            return {}
        key = self._key()
        if key is not None:
            key = (key, hashlib.sha256(np.ascontiguousarray(t, float).tobytes()).hexdigest(), timeline.h,
                   tuple((seg.n0, seg.n1) for seg in timeline.segments), tuple(timeline.X0), timeline.speed,
                   tuple(iface.magnet_x), tuple(iface.magnet_weight))
        out = _STATIC.get(key)
        if out is None:
            out = self._static(t, timeline, iface)
            _STATIC.put(key, out)
        return {name: v.copy() for name, v in out.items()}

    def _static(self, t: np.ndarray, timeline: Timeline, iface: VehicleInterface) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        on = timeline.coupled_mask(t)
        tt = t[on]
        # magnets at the same x (left and right, paired) load the girder alike
        offs, inv = np.unique(np.round(iface.magnet_x, 12), return_inverse=True)
        W = np.bincount(inv.ravel(), weights=iface.magnet_weight, minlength=len(offs))
        static_points = [(s, f"span{s + 1}.{point_label(f)}.", xi, True) for s, f, xi in self.points()]
        static_points += [(s, f"span{s + 1}.{label}.", xi, False) for s, label, xi, q in self.check_points()
                          if "deflection" in q]
        for s, base, xi, moment in static_points:  # the channel order
            for name in ("static_deflection", "static_bending_moment")[:2 if moment else 1]:
                out[base + name] = np.zeros(len(t))
        loads = [(x0 + xo, w) for x0 in timeline.X0 for xo, w in zip(offs, W)]
        for unit in range(self.modes.n_units):
            index = np.array([m.index for m in self.modes.modes if m.span == unit], dtype=int)  # its modes
            qs = _static_coordinates(self.modes, unit, loads, timeline.speed * tt)
            for s, base, xi, moment in (pt for pt in static_points if pt[0] == unit):
                for name, qn in (("static_deflection", "deflection"), ("static_bending_moment", "bending_moment"))[
                        :2 if moment else 1]:
                    # an explicit row sum: each sample independent of how many are computed
                    out[base + name][on] = (qs * self._row(s, xi, qn)[1][index]).sum(axis=1)
        return out


STATIC_BATCH = 1 << 15  # load positions evaluated at once by the quasi-static reference (bounds its memory)


def _static_coordinates(modes: ModalModel, unit: int, loads: list[tuple[float, float]], travel: np.ndarray
                        ) -> np.ndarray:
    """The quasi-static coordinates of the modes of one unit (steps x the unit's modes, in
    index order) under the loads ``(position at travel 0, force)`` at ``position + travel``,
    each while it is on the unit: the sum over the loads, in their order, of
    :meth:`~.ModalModel.static_histories` of each (on the unit's own modal model).  Only the
    modes with a vertical section shape take a vertical load (the others stay zero); their
    shapes are evaluated for many loads at once (in batches of :data:`STATIC_BATCH`
    positions, loads of one force together)."""
    start, length = float(modes.starts[unit]), float(modes.lengths[unit])
    mine = [m for m in modes.modes if m.span == unit]
    qs = np.zeros((len(travel), len(mine)))
    loaded = tuple(f for f in modes.families if SECTION_COMPONENT.get(f, 0) == 0)
    cols = np.array([j for j, m in enumerate(mine) if m.family in loaded], dtype=int)
    if not len(cols):
        return qs
    # the unit alone with those families: its modes are the unit's loaded modes in index order
    vert = ModalModel([modes.units[unit]], [start], loaded)
    qv = np.zeros((len(travel), len(cols)))  # the loaded modes' coordinates
    pending: list[tuple[np.ndarray, np.ndarray, float]] = []  # (steps, positions, force) of each load

    def flush() -> None:
        parts: list = [None] * len(pending)
        for w in dict.fromkeys(w for *_, w in pending):  # one evaluation per force value
            ids = [i for i, (*_, wi) in enumerate(pending) if wi == w]
            q = vert.static_histories(np.concatenate([pending[i][1] for i in ids])[:, None], [w])
            for i, qi in zip(ids, np.split(q, np.cumsum([len(pending[i][0]) for i in ids])[:-1])):
                parts[i] = qi
        for (k, *_), qi in zip(pending, parts):  # load by load, in the loads' order
            qv[k] += qi
        pending.clear()

    n_pending = 0
    for x0, w in loads:
        x = x0 + travel
        k = np.flatnonzero(on_unit(x, start, length))
        if len(k):
            pending.append((k, x[k], w))
            n_pending += len(k)
        if n_pending >= STATIC_BATCH:
            flush()
            n_pending = 0
    if pending:
        flush()
    qs[:, cols] = qv
    return qs

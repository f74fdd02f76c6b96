"""The time line of a run: when each vehicle may be on a span, the coupled segments, the
girder window of each segment, and the support crossings that are made step boundaries.

Girder windows: within a coupled segment only the units (spans) that some coupled vehicle
may touch need to be integrated with the vehicles.  Each segment therefore names a
*window*, ``window_units`` consecutive units of the layout that hold every unit touched
during the segment; the compiled step is built for the window's units only (the same code
for every window of one span type, whatever the layout's length), and the other units
vibrate freely.  ``window_units`` is the largest number of consecutive units any vehicle
group touches at once; a segment is cut wherever the units touched since its start no
longer fit in one window.  Each vehicle of a segment also has its own smaller window of
``vehicle_units`` consecutive units inside the segment's (the most one vehicle touches at
once), so that a vehicle of a long train evaluates the shapes of the units under it only.

A magnet or sensor crossing a span end sees the deflected girder's slope jump from
``phi'(0) q`` to 0: the right-hand side is not smooth there.  A fixed step that straddles
the instant would be only first-order accurate, with an error that depends on where the
instant falls in the step; the step that contains it is therefore split in two
(:meth:`Timeline.substeps`), and the kernel decides "on a span" at each step's middle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..guideway.layout import Layout
from ..vehicle.interface import VehicleInterface

__all__ = ["Timeline", "Segment"]


@dataclass(frozen=True)
class Segment:
    """Steps ``[n0, n1)`` during which the vehicles ``active`` may be on spans, integrated
    with the girder window of units ``first_unit .. first_unit + window_units - 1``."""

    n0: int
    n1: int
    active: tuple[int, ...]
    first_unit: int = 0
    vehicle_first: tuple[int, ...] = ()  # per active vehicle: first unit of its own window


@dataclass(frozen=True)
class Timeline:
    """Windows per vehicle, the coupled segments and the crossing geometry of one run."""

    n_steps: int
    h: float
    speed: float
    windows: tuple[tuple[int, int], ...]  # per vehicle: steps [n_in, n_out) possibly on a span
    segments: tuple[Segment, ...]
    span_ends: np.ndarray  # every span start and end, m
    point_offsets: np.ndarray  # distinct magnet/sensor offsets from the vehicle centre, m
    X0: np.ndarray
    window_units: int = 0  # units in every girder window (0: no coupled segment)
    vehicle_units: int = 0  # units in every vehicle's own window (at most window_units)

    @classmethod
    def empty(cls, n_steps: int, n_vehicles: int) -> "Timeline":
        return cls(n_steps, 0.0, 0.0, ((n_steps, n_steps),) * n_vehicles, (), np.zeros(0), np.zeros(0),
                   np.zeros(n_vehicles))

    @classmethod
    def of(cls, layout: Layout | None, iface: VehicleInterface, X0: np.ndarray, speed: float, h: float,
           n_steps: int, min_window: int = 1) -> "Timeline":
        """The time line of vehicles starting at ``X0`` over ``layout``; the girder windows
        and the vehicles' own windows hold at least ``min_window`` units
        (``layout.n_spans``: every vehicle sees every mode in the kernel)."""
        if layout is None or layout.n_spans == 0:
            return cls(n_steps, h, speed, ((n_steps, n_steps),) * len(X0), (), np.zeros(0), np.zeros(0), X0)
        rear, front = iface.extent
        starts = np.asarray(layout.span_starts, float)
        ends = np.array([layout.span_end(s) for s in range(layout.n_spans)])
        windows = [_window(n_steps, h, speed, x0 + rear, x0 + front, starts[0], ends[-1]) for x0 in X0]
        touch = [[_window(n_steps, h, speed, x0 + rear, x0 + front, a, b) for a, b in zip(starts, ends)]
                 for x0 in X0]
        segments, k_units, k_vehicle = _windowed(_segments(windows), touch, layout.n_spans, min_window)
        span_ends = np.unique(np.concatenate([starts, ends]))
        offs = np.unique(np.round(np.concatenate([iface.magnet_x, iface.sensor_x]), 12))
        return cls(n_steps, h, speed, tuple(windows), segments, span_ends, offs, np.asarray(X0, float), k_units,
                   k_vehicle)

    @property
    def slots(self) -> int:
        """Vehicles at most on the spans at once (the coupled model's vehicle slots)."""
        return max([len(s.active) for s in self.segments], default=0)

    def crossing_times(self, vehicles: Sequence[int]) -> np.ndarray:
        """Times at which a magnet or sensor of the given vehicles passes a span end."""
        if len(self.span_ends) == 0 or self.speed == 0:  # parked: no point crosses a support
            return np.zeros(0)
        X0 = self.X0[list(vehicles)]
        t = (self.span_ends[:, None, None] - X0[None, :, None] - self.point_offsets[None, None, :]) / self.speed
        return np.unique(t.ravel())

    def substeps(self, n0: int, n1: int, vehicles: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step start times and lengths of the coupled interval [n0 h, n1 h): the uniform grid
        with every support crossing made a step boundary.  ``on_grid`` marks the starts on
        the uniform grid, the only ones recorded."""
        h = self.h
        grid = np.arange(n0, n1) * h
        tc = self.crossing_times(vehicles)
        k = np.floor(tc / h + 1e-12).astype(np.int64)
        frac = tc / h - k
        tc = tc[(k >= n0) & (k < n1) & (frac > 1e-9) & (frac < 1 - 1e-9)]
        ts = np.concatenate([grid, tc])
        on_grid = np.concatenate([np.ones(len(grid), bool), np.zeros(len(tc), bool)])
        order = np.argsort(ts, kind="stable")
        ts, on_grid = ts[order], on_grid[order]
        hs = np.diff(np.append(ts, n1 * h))
        return ts, hs, on_grid

    def coupled_mask(self, t: np.ndarray) -> np.ndarray:
        """True at the times that lie in a coupled segment (outside, no point is on a span)."""
        on = np.zeros(len(t), bool)
        for seg in self.segments:
            on |= (t >= seg.n0 * self.h - 1e-12) & (t < seg.n1 * self.h - 1e-12)
        return on


def _segments(windows: Sequence[tuple[int, int]]) -> tuple[Segment, ...]:
    """Consecutive [n0, n1) intervals between the window edges, with the vehicles on spans."""
    ev = sorted({n for w in windows for n in w if w[0] < w[1]})
    segs = []
    for a, b in zip(ev[:-1], ev[1:]):
        segs.append(Segment(a, b, tuple(i for i, (ni, no) in enumerate(windows) if ni <= a < no)))
    return tuple(segs)


def _window(n_steps: int, h: float, speed: float, rear: float, front: float, a: float, b: float
            ) -> tuple[int, int]:
    """Steps ``[n_in, n_out)`` during which a vehicle whose points span ``[rear, front]`` at
    t = 0 may have a point on ``[a, b)`` (one step of margin each side); a parked vehicle
    touching it is on it for the whole run."""
    if speed == 0:
        return (0, n_steps) if (front >= a and rear < b) else (n_steps, n_steps)
    n_in = max(0, min(n_steps, int(math.floor((a - front) / speed / h)) - 1))
    n_out = max(n_in, min(n_steps, int(math.ceil((b - rear) / speed / h)) + 1))
    return n_in, n_out


def _touched(segment: Segment, touch: Sequence[Sequence[tuple[int, int]]]) -> list[tuple[int, int, dict]]:
    """The segment cut at every edge of a unit window of its vehicles: ``(n0, n1, {vehicle:
    units touched})`` for each piece."""
    cuts = {segment.n0, segment.n1}
    for i in segment.active:
        for a, b in touch[i]:
            cuts.update(n for n in (a, b) if segment.n0 < n < segment.n1 and a < b)
    ev = sorted(cuts)
    return [(a, b, {i: {u for u, (ni, no) in enumerate(touch[i]) if ni <= a < no} for i in segment.active})
            for a, b in zip(ev[:-1], ev[1:])]


def _span(units: set) -> int:
    """How many consecutive units hold ``units`` (0 for none)."""
    return max(units) - min(units) + 1 if units else 0


def _windowed(segments: Sequence[Segment], touch: Sequence[Sequence[tuple[int, int]]], n_units: int,
              min_window: int = 1) -> tuple[tuple[Segment, ...], int, int]:
    """The segments cut so that the units touched in each fit one window of consecutive
    units and those each vehicle touches fit its own window; each segment with its
    window's first unit and each vehicle's.  Also the two window sizes: the widest range
    of units touched at once by all vehicles and by one vehicle (each at least
    ``min_window`` and at most ``n_units``, the second at most the first)."""
    pieces = [_touched(seg, touch) for seg in segments]
    k = max([_span(set().union(*u.values())) for p in pieces for _, _, u in p] + [min_window])
    k = min(k, n_units)
    kv = min(max([_span(v) for p in pieces for _, _, u in p for v in u.values()] + [min_window]), k)
    out: list[Segment] = []
    for seg, parts in zip(segments, pieces):
        n0, units = seg.n0, {i: set() for i in seg.active}
        for a, b, u in parts:
            merged = {i: units[i] | u[i] for i in seg.active}
            if _span(set().union(*merged.values())) > k or max(map(_span, merged.values()), default=0) > kv:
                out.append(_segment(seg, n0, a, units, k, kv, n_units))
                n0, merged = a, u
            units = merged
        out.append(_segment(seg, n0, seg.n1, units, k, kv, n_units))
    return tuple(out), k, kv


def _segment(seg: Segment, n0: int, n1: int, units: dict, k: int, kv: int, n_units: int) -> Segment:
    """The piece [n0, n1) of ``seg`` whose vehicles touch ``units``, with its windows."""
    first = min(min(set().union(*units.values()), default=0), n_units - k)
    own = tuple(min(min(units[i], default=first), first + k - kv) for i in seg.active)
    return Segment(n0, n1, seg.active, first, own)

"""The fade-in of a track irregularity: any profile, multiplied by a smooth ramp.

A run starts with every magnet and sensor on untouched rail; the irregularity then fades in
over ``length`` m from ``x0`` with the raised-cosine weight
``w(x) = (1 - cos(pi u)) / 2``, ``u = clip((x - x0) / length, 0, 1)``, so the profile, its
slope and its curvature start from zero.  :class:`TaperedProfile` wraps any profile object
with ``evaluate(channel, x, order)`` (and, when it has one, its ``evaluate_many``) and
returns the derivatives of the product ``w r`` by the Leibniz rule; any other attribute
is the wrapped profile's.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

__all__ = ["TaperedProfile"]


class TaperedProfile:
    """``profile`` faded in over ``[x0, x0 + length]`` (m); ``length = 0`` applies none."""

    def __init__(self, profile: Any, x0: float, length: float):
        self.profile = profile
        self.x0 = float(x0)
        self.length = float(length)

    def __getattr__(self, name: str):
        """Everything else (amplitudes, metadata, plot, ...) is the wrapped profile's."""
        if name == "profile":  # not set yet (e.g. while unpickling)
            raise AttributeError(name)
        return getattr(self.profile, name)

    @property
    def is_zero(self) -> bool:
        """True for a profile without any content (a synthetic one with no harmonics)."""
        return getattr(self.profile, "n_harmonics", 1) == 0

    def weight(self, x: np.ndarray) -> tuple[Any, Any, Any]:
        """``(w, w', w'')`` at x, or ``(1.0, 0.0, 0.0)`` when every x is past the ramp."""
        L = self.length
        if L <= 0 or x.min() >= self.x0 + L:
            return 1.0, 0.0, 0.0
        u = np.clip((x - self.x0) / L, 0.0, 1.0)
        inside = (u > 0) & (u < 1)
        w = 0.5 * (1 - np.cos(np.pi * u))
        dw = np.where(inside, 0.5 * np.pi / L * np.sin(np.pi * u), 0.0)
        ddw = np.where(inside, 0.5 * (np.pi / L) ** 2 * np.cos(np.pi * u), 0.0)
        return w, dw, ddw

    def _raw(self, x: np.ndarray, requests: list[tuple[str, int]]) -> dict:
        if hasattr(self.profile, "evaluate_many"):
            return self.profile.evaluate_many(x, requests)
        return {(ch, o): self.profile.evaluate(ch, x.ravel(), order=o).reshape(x.shape) for ch, o in requests}

    def evaluate_many(self, x: Any, orders: dict[str, int] | Iterable[tuple[str, int]]) -> dict:
        """Tapered values ``{(channel, order): array}`` at x; ``orders`` maps each channel to
        the highest derivative order needed (or lists ``(channel, order)`` requests).  Past
        the ramp the weight is exactly 1 and its derivatives 0, so only the points on or
        before the ramp are weighted; up to the ramp's start (``x <= x0``) the weight and
        its derivatives are exactly 0, so the profile is not evaluated there (the rear
        vehicles of a train wait there: a quarter of the Sec. 5.3 train's points)."""
        x = np.asarray(x, dtype=float)
        if not isinstance(orders, dict):
            top: dict[str, int] = {}
            for ch, o in orders:
                top[ch] = max(top.get(ch, 0), int(o))
            orders = top
        requests = [(ch, o) for ch, n in orders.items() for o in range(n + 1)]
        if self.length <= 0 or x.size == 0 or x.min() >= self.x0 + self.length:
            return self._raw(x, requests)
        flat = x.ravel()
        live = np.flatnonzero(flat > self.x0)
        if live.size == flat.size:
            return self._tapered(x, orders, requests)
        out = {r: np.zeros(x.shape) for r in requests}
        if live.size:
            for r, v in self._tapered(flat[live], orders, requests).items():
                out[r].ravel()[live] = v
        return out

    def _tapered(self, x: np.ndarray, orders: dict[str, int], requests: list[tuple[str, int]]) -> dict:
        """:meth:`evaluate_many` at points that are all past the ramp's start."""
        r = self._raw(x, requests)
        if x.min() >= self.x0 + self.length:
            return r
        flat = x.ravel()
        ramp = np.flatnonzero(flat < self.x0 + self.length)
        w, dw, ddw = self.weight(flat[ramp])
        out = {}
        for ch, n in orders.items():
            r0 = r[(ch, 0)].ravel()[ramp]
            out[(ch, 0)] = _put(r[(ch, 0)], ramp, w * r0)
            if n >= 1:
                r1 = r[(ch, 1)].ravel()[ramp]
                out[(ch, 1)] = _put(r[(ch, 1)], ramp, dw * r0 + w * r1)
            if n >= 2:
                out[(ch, 2)] = _put(r[(ch, 2)], ramp, ddw * r0 + 2 * dw * r1 + w * r[(ch, 2)].ravel()[ramp])
        return out

    def evaluate(self, channel: str, x: Any, order: int = 0) -> np.ndarray:
        """One tapered channel and derivative order at x."""
        return self.evaluate_many(x, {channel: int(order)})[(channel, int(order))]


def _put(values: np.ndarray, index: np.ndarray, new: np.ndarray) -> np.ndarray:
    """A copy of ``values`` with the flat positions ``index`` replaced by ``new``."""
    out = np.array(values, dtype=float)
    out.ravel()[index] = new
    return out

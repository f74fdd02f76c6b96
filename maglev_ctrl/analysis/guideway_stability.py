"""Levitation stability with the girder in the loop: the report at one frozen position and
the scan over positions and speeds.

The report is the rigid-track :class:`~maglev_ctrl.analysis.linear.StabilityReport` (poles
with labels, loop-at-a-time margins, multiloop disk margin, common gain margin) computed by
the same code on the :class:`~maglev_ctrl.analysis.coupled.CoupledLinearModel`, plus the
damping each girder mode has with the vehicle on it beside its structural damping: a
coupled damping ratio above the structural one means the controller takes energy out of
that mode, below it that the controller feeds it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from ..config.params import Params
from ..config.scenario import Scenario
from ..vehicle.model import VehicleModel, build_vehicle
from . import linear
from .coupled import CoupledLinearModel
from .delay import with_loop_delay

__all__ = ["GirderModeDamping", "GuidewayStabilityReport", "PositionScan", "on_guideway_model",
           "girder_damping", "guideway_stability_report", "position_scan", "DiskMarginSearch"]


@dataclass(frozen=True)
class GirderModeDamping:
    """One girder mode: its structural frequency and damping and those of the coupled pole
    that carries it (largest participation of that mode)."""

    label: str
    freq_hz_structural: float
    zeta_structural: float
    freq_hz: float
    zeta: float
    participation: float  # share of the mode's states in the coupled pole (0..1)

    @property
    def zeta_added(self) -> float:
        return self.zeta - self.zeta_structural

    def to_dict(self) -> dict:
        return {**asdict(self), "zeta_added": self.zeta_added}


def on_guideway_model(scenario: Scenario, params: Params, position: float | Sequence[float], speed: float = 0.0,
                      model: VehicleModel | None = None, layout=None, omega: np.ndarray | None = None,
                      zeta: np.ndarray | None = None) -> CoupledLinearModel:
    """The coupled linear model of the scenario's vehicle(s) on its layout; ``position`` is
    each vehicle centre measured from the start of the first span (m; 12.5 = centred on a
    25 m span), ``speed`` in m/s."""
    from ..guideway.modal import FAMILIES
    from ..simulation.plan import FAMILIES_2D, build_layout

    model = model or build_vehicle(params, scenario.model)
    layout = build_layout(scenario, params) if layout is None else layout
    if layout is None or not layout.n_spans:
        raise ValueError(f"{scenario.source}: the scenario has a rigid track (no span); the on-guideway "
                         f"analysis needs scenario.layout.n_spans >= 1 and rigid_track = false")
    modes = layout.modal_model(FAMILIES if model.kind == "3d" else FAMILIES_2D)
    x0 = float(layout.span_starts[0])
    xs = [x0 + float(x) for x in np.atleast_1d(position)]
    return CoupledLinearModel(model, modes, xs, speed, params["guideway.torsion_coupling"], omega=omega, zeta=zeta,
                              params=params)


def girder_damping(cm: CoupledLinearModel, pole_list: Sequence[linear.Pole]) -> list[GirderModeDamping]:
    """For each girder mode the oscillatory coupled pole in which that mode's states take
    the largest share (from the poles' participation factors)."""
    out = []
    for label, om, z in cm.girder_modes():
        best, share = None, -1.0
        for p in pole_list:
            if p.im < 0:
                continue
            s = dict(p.participation).get(label, 0.0)
            if s > share:
                best, share = p, s
        out.append(GirderModeDamping(label, om / (2 * math.pi), z, best.freq_hz, best.damping, share))
    return out


@dataclass(frozen=True)
class GuidewayStabilityReport:
    """The rigid-track report's content for the coupled model, with the girder-mode table."""

    report: linear.StabilityReport
    positions_m: tuple[float, ...]  # vehicle centres from the start of the first span
    speed_kmh: float
    girder: list[GirderModeDamping]

    @property
    def stable(self) -> bool:
        return self.report.stable

    @property
    def least_girder_damping(self) -> float:
        return min(g.zeta for g in self.girder)

    def to_dict(self) -> dict:
        return {**self.report.to_dict(), "positions_m": list(self.positions_m), "speed_kmh": self.speed_kmh,
                "least_girder_damping": self.least_girder_damping,
                "girder_modes": [g.to_dict() for g in self.girder]}

    def girder_table(self) -> str:
        rows = [f"{'girder mode':<22} {'f struct [Hz]':>13} {'zeta struct':>11} {'f coupled [Hz]':>14} "
                f"{'zeta coupled':>12} {'added':>9}"]
        for g in self.girder:
            rows.append(f"{g.label:<22} {g.freq_hz_structural:13.4f} {g.zeta_structural:11.5f} {g.freq_hz:14.4f} "
                        f"{g.zeta:12.5f} {g.zeta_added:+9.5f}")
        return "\n".join(rows)


def guideway_stability_report(cm: CoupledLinearModel, positions_m: Sequence[float], speed_kmh: float,
                              margins: bool = True, multiloop: bool = True) -> GuidewayStabilityReport:
    """Poles, margins and girder-mode damping of a coupled model (the margin code of
    :mod:`maglev_ctrl.analysis.linear` with the girder in the loop, and the loop delay
    ``controller.loop_delay_s`` as a Pade filter when it is not 0)."""
    from .. import __version__

    dm = with_loop_delay(cm)  # controller.loop_delay_s (Pade); cm itself when 0
    pl = linear.poles(dm)
    sa = max(p.re for p in pl)
    rep = linear.StabilityReport(
        model=cm.kind, n_states=dm.n_states, stable=sa < 0, spectral_abscissa=sa, poles=pl,
        loops=linear.loop_margins(dm) if margins else [],
        multiloop_disk_margin=linear.disk_margin(dm) if multiloop else None,
        common_gain=linear.common_gain_margin(dm) if margins and sa < 0 else None, version=__version__)
    return GuidewayStabilityReport(rep, tuple(float(x) for x in positions_m), float(speed_kmh),
                                   girder_damping(cm, pl))


class DiskMarginSearch:
    """The multiloop disk margin of :func:`~maglev_ctrl.analysis.linear.disk_margin` (the
    same frequency grid and refinement, the same structured bound ``ab13md`` at each
    frequency) with far fewer calls of that bound, warm-started along a scan.

    At every grid frequency ``w`` the balanced sensitivity ``M(w)`` is evaluated (cheap);
    for any positive diagonal ``D``, ``sigma_max(D M D^-1)`` bounds the structured
    singular value from above, so ``1 / sigma_max(D M D^-1)`` bounds the disk margin at
    ``w`` from below.  The bound ``ab13md`` is called at the frequency with the smallest
    lower bound, its scaling ``D`` is added to the set that tightens the lower bounds of
    the other frequencies, and this repeats until every frequency not yet evaluated has a
    lower bound above the smallest margin found: that is the grid minimum, as the full
    computation finds it.  The scalings found are kept for the next model of a scan
    (``keep`` of them), so a neighbour position starts with bounds that are already tight
    near its critical frequency.  ``calls`` counts the ``ab13md`` calls."""

    def __init__(self, keep: int = 6):
        self.keep, self.scalings, self.calls = int(keep), [], 0

    @staticmethod
    def _sensitivity(L, om: np.ndarray) -> np.ndarray:
        import control

        I = control.ss([], [], [], np.eye(L.ninputs))
        mag, ph, _ = (I.feedback(L) - 0.5 * I).frequency_response(om)
        return (mag * np.exp(1j * ph)).transpose(2, 0, 1)

    def _grid_min(self, M: np.ndarray) -> tuple[int, float]:
        from slycot import ab13md

        n = M.shape[1]
        blocks, types = np.ones(n, int), 2 * np.ones(n, int)
        lb = 1.0 / np.linalg.norm(M, 2, axis=(1, 2))
        for d in self.scalings:
            lb = np.maximum(lb, 1.0 / np.linalg.norm(d[:, None] * M / d[None, :], 2, axis=(1, 2)))
        exact = np.full(len(M), np.inf)
        todo = np.ones(len(M), bool)
        while todo.any():
            k = int(np.flatnonzero(todo)[np.argmin(lb[todo])])
            if lb[k] >= exact.min():
                break
            mu, d, _g, _x = ab13md(M[k], blocks, types)
            self.calls += 1
            exact[k], todo[k] = 1.0 / mu, False
            d = np.asarray(d, float)
            if np.all(d > 0):
                self.scalings = (self.scalings + [d])[-self.keep:]
                lb = np.maximum(lb, 1.0 / np.linalg.norm(d[:, None] * M / d[None, :], 2, axis=(1, 2)))
        i = int(np.argmin(exact))
        return i, float(exact[i])

    def __call__(self, model) -> linear.DiskMargin:
        """The disk margin of ``model`` (any model the margin code takes)."""
        L = linear.all_loops_open(model)
        om = linear.DISK_GRID_RAD_S
        i, a = self._grid_min(self._sensitivity(L, om))
        om2 = linear.disk_margin_refine_grid(om, i)
        j, a2 = self._grid_min(self._sensitivity(L, om2))
        if a2 < a:
            return linear.DiskMargin.from_alpha(a2, om2[j] / (2 * math.pi))
        return linear.DiskMargin.from_alpha(a, om[i] / (2 * math.pi))


@dataclass(frozen=True)
class PositionScan:
    """Figures over positions (rows) and speeds (columns)."""

    positions_m: np.ndarray
    speeds_kmh: np.ndarray
    spectral_abscissa: np.ndarray  # 1/s
    least_girder_damping: np.ndarray  # -
    disk_margin: np.ndarray  # alpha; nan when not computed

    def to_dict(self) -> dict:
        f = lambda a: [[None if not math.isfinite(v) else float(v) for v in row] for row in a]  # noqa: E731
        return {"positions_m": self.positions_m.tolist(), "speeds_kmh": self.speeds_kmh.tolist(),
                "spectral_abscissa": f(self.spectral_abscissa), "least_girder_damping": f(self.least_girder_damping),
                "disk_margin": f(self.disk_margin), "stable": bool(np.all(self.spectral_abscissa < 0))}


@linear.one_blas_thread
def position_scan(scenario: Scenario, params: Params, positions_m: Sequence[float], speeds_kmh: Sequence[float] = (0.0,),
                  multiloop: bool = True, disk_freq_hz: Sequence[float] | None = None) -> PositionScan:
    """Spectral abscissa, least girder-mode damping and (``multiloop``) the multiloop disk
    margin of one vehicle at each position (centre from the first span's start, m) and
    speed (km/h).  The disk margin on the default grid is :class:`DiskMarginSearch`'s,
    warm-started from the previous position; ``disk_freq_hz`` gives a grid of its own
    (every frequency evaluated)."""
    model = build_vehicle(params, scenario.model)
    from ..simulation.plan import build_layout

    layout = build_layout(scenario, params)
    P, S = np.asarray(positions_m, float), np.asarray(speeds_kmh, float)
    sa, zmin, dm = (np.full((len(P), len(S)), np.nan) for _ in range(3))
    search = DiskMarginSearch()
    for j, v in enumerate(S):
        for i, x in enumerate(P):
            cm = on_guideway_model(scenario, params, x, v / 3.6, model=model, layout=layout)
            delayed = with_loop_delay(cm)
            pl = linear.poles(delayed)
            sa[i, j] = max(p.re for p in pl)
            zmin[i, j] = min(g.zeta for g in girder_damping(cm, pl))
            if multiloop:
                dm[i, j] = (search(delayed) if disk_freq_hz is None else
                            linear.disk_margin(delayed, disk_freq_hz)).disk_margin
    return PositionScan(P, S, sa, zmin, dm)


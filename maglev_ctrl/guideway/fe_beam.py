"""Beam finite-element modes of a guideway unit: continuous girders, elastic bearings, piers.

A unit is one straight girder of constant section over N spans (span lengths given), on
N + 1 supports (bearing lines).  Its modes are computed by a small finite-element model
assembled here and solved with ``scipy.linalg.eigh`` (generalised symmetric eigenproblem
K phi = omega^2 M phi, eigenvectors normalised to phi^T M phi = 1), and returned as
:class:`~maglev_ctrl.guideway.mode_file.TabulatedModes` on the FE nodes.

Model
-----
* **Vertical and lateral bending**: Euler-Bernoulli beam, Hermite cubic elements (nodal
  deflection and slope), consistent mass ``rho A``; stiffness ``E I_y`` (vertical) and
  ``E I_z`` (lateral).  The two planes are uncoupled (doubly symmetric section with the
  shear centre at the centroid, as in the paper's Eq. 29).
* **Torsion**: Saint-Venant torsion bar, linear elements, stiffness ``G J``, lumped mass
  inertia ``rho I_p`` (exact nodal shapes and normalisation, frequency error O(h^2); see
  :func:`torsion_matrices`), on a mesh ``torsion_refinement`` times finer than the bending
  one.
* **Supports** (:class:`Support`, one per bearing line): each bearing line is pinned in
  bending (no rotational restraint) with a vertical and a lateral bearing stiffness
  (``inf`` = rigid, the default).  Twist is **fixed at every support** (assumption: a box
  girder sits on two bearings per line, or on fork bearings, which restrain the twist far
  more than the torsion bar does).  A **pier** under a support is a lumped mass (pier-top
  mass, kg) on a spring to ground (pier stiffness, N/m, vertical and lateral), in series
  with the bearing: girder -- bearing spring -- pier mass -- pier spring -- ground.  A
  massless pier adds the series spring only; a rigid bearing puts the pier mass on the
  girder node.
* Section properties, modal damping (per family), the number of modes and ``H_g`` are the
  fields of :class:`~maglev_ctrl.guideway.girder.GirderProperties` (``length`` is not used;
  the span lengths are given).  By default a unit keeps ``n_modes(family)`` modes per span
  and family (e.g. 30 vertical modes for a three-span girder with 10 per span).

Outputs per mode: family, omega, zeta, nodal section shapes (w, v, theta), the part of the
modal mass carried by the pier masses (``lumped_fraction``), and the bending moments at the
nodes (``My = -E I_y w''``, ``Mz = -E I_z v''``) recovered from the element end forces
``K_e u_e - omega^2 M_e u_e`` (exact nodal equilibrium, more accurate than the element
curvature).  Sign of each mode: the first nodal value beyond 0.1 % of the peak is
positive (the convention of the analytic sines).
"""

from __future__ import annotations

import copy
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.linalg import eigh

from ..config.params import ParameterError
from .girder import GirderProperties
from .mode_file import TabulatedModes

__all__ = ["Support", "FEUnit", "fe_modes", "fe_modal_mass", "bending_matrices", "torsion_matrices",
           "FE_CACHE_SIZE"]


@dataclass(frozen=True)
class Support:
    """One bearing line: bearing stiffnesses (N/m, ``inf`` rigid) and an optional pier
    (pier-top mass in kg and pier stiffnesses in N/m, ``inf`` = a rigid pier)."""

    k_vertical: float = math.inf
    k_lateral: float = math.inf
    pier_mass: float = 0.0
    pier_k_vertical: float = math.inf
    pier_k_lateral: float = math.inf

    def __post_init__(self) -> None:
        for name in ("k_vertical", "k_lateral", "pier_k_vertical", "pier_k_lateral", "pier_mass"):
            v = getattr(self, name)
            ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            lo_ok = ok and (float(v) >= 0 if name == "pier_mass" else float(v) > 0)
            if not (lo_ok and not math.isnan(float(v)) and (name != "pier_mass" or math.isfinite(float(v)))):
                raise ParameterError(f"Support: '{name}' = {v!r}; expected "
                                     + ("a mass >= 0 in kg" if name == "pier_mass" else "a stiffness > 0 in N/m "
                                        "(inf for rigid)"))
            object.__setattr__(self, name, float(v))

    def direction(self, family: str) -> tuple[float, float, float]:
        """(bearing stiffness, pier mass, pier stiffness) for 'vertical' or 'lateral'."""
        if family == "vertical":
            return self.k_vertical, self.pier_mass, self.pier_k_vertical
        return self.k_lateral, self.pier_mass, self.pier_k_lateral


@dataclass(frozen=True)
class FEUnit:
    """A girder of the section ``props`` over spans ``span_lengths`` (m) on ``supports``
    (``len(span_lengths) + 1`` of them; default all rigid), meshed with
    ``elements_per_span`` equal Hermite bending elements per span and
    ``torsion_refinement`` times as many linear torsion elements; the modes are tabulated
    on the torsion nodes (the bending field is evaluated there by its Hermite
    interpolation).  ``n_modes`` maps a family to the number of modes kept (default
    ``props.n_modes(family) * n_spans``)."""

    props: GirderProperties
    span_lengths: tuple[float, ...]
    supports: tuple[Support, ...] | None = None
    elements_per_span: int = 100
    torsion_refinement: int = 4
    n_modes: dict[str, int] = field(default_factory=dict)
    name: str = "fe_unit"

    def __post_init__(self) -> None:
        spans = tuple(self.span_lengths)
        if not spans or not all(isinstance(s, (int, float)) and math.isfinite(s) and s > 0 for s in spans):
            raise ParameterError(f"FEUnit '{self.name}': span_lengths = {self.span_lengths!r}; expected one or more "
                                 f"lengths > 0 in m")
        object.__setattr__(self, "span_lengths", tuple(float(s) for s in spans))
        sup = tuple(self.supports) if self.supports is not None else tuple(Support() for _ in range(len(spans) + 1))
        if len(sup) != len(spans) + 1 or not all(isinstance(s, Support) for s in sup):
            raise ParameterError(f"FEUnit '{self.name}': {len(sup)} supports for {len(spans)} spans; expected "
                                 f"{len(spans) + 1} Support objects (one per bearing line)")
        object.__setattr__(self, "supports", sup)
        for key, lo in (("elements_per_span", 2), ("torsion_refinement", 1)):
            ne = getattr(self, key)
            if isinstance(ne, bool) or not isinstance(ne, (int, np.integer)) or ne < lo:
                raise ParameterError(f"FEUnit '{self.name}': {key} = {ne!r}; expected an integer >= {lo}")
        for fam, n in self.n_modes.items():
            if fam not in ("vertical", "lateral", "torsion") or not isinstance(n, int) or n < 0:
                raise ParameterError(f"FEUnit '{self.name}': n_modes[{fam!r}] = {n!r}; expected an integer >= 0 "
                                     f"for 'vertical', 'lateral' or 'torsion'")

    @property
    def length(self) -> float:
        return float(sum(self.span_lengths))

    def modes_of(self, family: str) -> int:
        return self.n_modes.get(family, self.props.n_modes(family) * len(self.span_lengths))

    def nodes(self, refinement: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node positions, element lengths and the node index of each support of the mesh
        with ``refinement * elements_per_span`` elements per span."""
        ne = self.elements_per_span * refinement
        xs, h, sup = [0.0], [], [0]
        for L in self.span_lengths:
            x0 = xs[-1]
            xs += list(x0 + L * np.arange(1, ne + 1) / ne)
            h += [L / ne] * ne
            sup.append(len(xs) - 1)
        xs[-1] = self.length
        return np.array(xs), np.array(h), np.array(sup)

    def grid(self) -> np.ndarray:
        """The output grid: the nodes of the torsion mesh."""
        return self.nodes(self.torsion_refinement)[0]

    def value_key(self) -> tuple:
        """A hashable value identity of the unit (equal for units of equal fields)."""
        return (self.props, self.span_lengths, self.supports, self.elements_per_span, self.torsion_refinement,
                tuple(sorted(self.n_modes.items())), self.name)


def bending_matrices(EI: float, mu: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Hermite Euler-Bernoulli element (DOFs w1, w1', w2, w2'): stiffness and consistent
    mass for bending stiffness ``EI``, mass per length ``mu``, element length ``h``."""
    k = EI / h ** 3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    m = mu * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                 [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    return k, m


def torsion_matrices(GJ: float, inertia: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear Saint-Venant torsion element: stiffness and the lumped (diagonal) mass inertia
    ``inertia h / 2 diag(1, 1)``.  Lumped rather than consistent: on a uniform mesh the
    eigenvectors are then the exact sines sampled at the nodes and phi^T M phi is the
    trapezoidal rule, exact for them, so the mass-normalised nodal values equal the
    continuum's and the tabulated shapes integrate to 1 on their spline; the frequency error
    is -(k h)^2 / 24 (k = n pi / L), against +(k h)^2 / 24 for the consistent mass."""
    return GJ / h * np.array([[1.0, -1.0], [-1.0, 1.0]]), inertia * h / 2 * np.eye(2)


def _supports_bending(unit: FEUnit, family: str, K: np.ndarray, M: np.ndarray, sup_nodes: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Add bearings and piers of one bending plane; returns K, M (grown by the pier DOFs),
    the pier-mass matrix and the constrained DOFs."""
    n0 = K.shape[0]
    extra = [s for s in unit.supports if s.direction(family)[1] > 0 and math.isfinite(s.direction(family)[2])
             and math.isfinite(s.direction(family)[0])]
    n = n0 + len(extra)
    Kg, Mg, Ml = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    Kg[:n0, :n0], Mg[:n0, :n0] = K, M
    fixed, p = [], n0
    for s, node in zip(unit.supports, sup_nodes):
        kb, mp, kp = s.direction(family)
        d = 2 * int(node)
        pier = mp > 0 and math.isfinite(kp)
        if pier and math.isfinite(kb):  # girder -- kb -- pier mass -- kp -- ground
            Kg[d, d] += kb
            Kg[p, p] += kb + kp
            Kg[d, p] -= kb
            Kg[p, d] -= kb
            Ml[p, p] += mp
            p += 1
        elif pier:  # rigid bearing: the pier top moves with the girder
            Kg[d, d] += kp
            Ml[d, d] += mp
        else:
            k = 1.0 / (1.0 / kb + 1.0 / kp) if (math.isfinite(kb) or math.isfinite(kp)) else math.inf
            if math.isfinite(k):
                Kg[d, d] += k
            else:
                fixed.append(d)
    return Kg, Mg + Ml, Ml, fixed


def _solve(K: np.ndarray, M: np.ndarray, fixed: Sequence[int], n_modes: int, what: str
           ) -> tuple[np.ndarray, np.ndarray]:
    free = np.setdiff1d(np.arange(K.shape[0]), np.asarray(fixed, dtype=int))
    if n_modes > free.size:
        raise ParameterError(f"{what}: {n_modes} modes asked from {free.size} free DOFs; expected more "
                             f"elements_per_span or fewer modes")
    lam, vec = eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], subset_by_index=[0, n_modes - 1])
    if np.any(lam <= 0):
        raise ParameterError(f"{what}: eigenvalue {lam.min():.6g} <= 0 (a mechanism); expected a supported unit")
    phi = np.zeros((K.shape[0], n_modes))
    phi[free] = vec
    return np.sqrt(lam), phi


def _sign_flips(values: np.ndarray) -> np.ndarray:
    """+-1 per column so that the first value beyond 0.1 % of the column's peak is positive."""
    first = np.argmax(np.abs(values) > 1e-3 * np.max(np.abs(values), axis=0), axis=0)
    return np.where(values[first, np.arange(values.shape[1])] < 0, -1.0, 1.0)


def _hermite(s: np.ndarray, h: float) -> np.ndarray:
    """Hermite cubic shape functions (w1, w1', w2, w2') at s = xi/h in [0, 1], (len(s), 4)."""
    return np.column_stack([1 - 3 * s ** 2 + 2 * s ** 3, h * (s - 2 * s ** 2 + s ** 3), 3 * s ** 2 - 2 * s ** 3,
                            h * (s ** 3 - s ** 2)])


def _inertia_moment_weights(s: np.ndarray, h: float) -> np.ndarray:
    """G (len(s), 4): the moment at xi = s h of an element with zero end moments under the
    load N(t) u (per unit u), i.e. integral_0^h g(xi, t) N(t) dt with the Green's function
    of M'' = -p; Gauss-Legendre on [0, xi] and [xi, h] (exact: the integrand is quartic)."""
    gt, gw = np.polynomial.legendre.leggauss(4)
    out = np.zeros((s.size, 4))
    for j, xi in enumerate(s * h):
        for lo, hi, g in ((0.0, xi, lambda t: t * (h - xi) / h), (xi, h, lambda t: xi * (h - t) / h)):
            if hi > lo:
                t = 0.5 * (hi - lo) * (gt + 1) + lo
                out[j] += (0.5 * (hi - lo) * gw * g(t)) @ _hermite(t / h, h)
    return out


def _bending_fine(unit: FEUnit, EI: float, phi: np.ndarray, omega: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Deflection and bending moment M = -EI w'' of the FE modes on the output grid: the
    Hermite field, and the moment from each element's end forces K_e u - omega^2 M_e u
    (exact nodal equilibrium) plus the moment of the element's inertia load in between."""
    r, mu = unit.torsion_refinement, unit.props.mass_per_length
    s = np.arange(r + 1) / r
    n_fine = unit.grid().size
    w, M, hits = np.zeros((n_fine, omega.size)), np.zeros((n_fine, omega.size)), np.zeros(n_fine)
    e0 = 0
    for L in unit.span_lengths:
        ne = unit.elements_per_span
        h = L / ne
        ke, me = bending_matrices(EI, mu, h)
        dofs = 2 * (e0 + np.arange(ne))[:, None] + np.arange(4)[None, :]
        U = phi[dofs]  # (ne, 4, n_modes)
        f = np.einsum("ij,ejm->eim", ke, U) - np.einsum("ij,ejm->eim", me, U) * omega ** 2
        N, G = _hermite(s, h), _inertia_moment_weights(s, h)
        we = np.einsum("sj,ejm->esm", N, U)
        Me = ((1 - s)[None, :, None] * f[:, 1:2, :] - s[None, :, None] * f[:, 3:4, :]
              + np.einsum("sj,ejm->esm", G, U) * mu * omega ** 2)
        rows = r * (e0 + np.arange(ne))[:, None] + np.arange(r + 1)[None, :]
        np.add.at(w, rows, we)
        np.add.at(M, rows, Me)
        np.add.at(hits, rows, 1.0)
        e0 += ne
    return w / hits[:, None], M / hits[:, None]


def _bending_modes(unit: FEUnit, family: str) -> dict[str, np.ndarray] | None:
    n_modes = unit.modes_of(family)
    if n_modes == 0:
        return None
    pr = unit.props
    EI = pr.EI_y if family == "vertical" else pr.EI_z
    x, h, sup = unit.nodes()
    nd = 2 * x.size
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e, he in enumerate(h):
        ke, me = bending_matrices(EI, pr.mass_per_length, he)
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += ke
        M[sl, sl] += me
    K, M, Ml, fixed = _supports_bending(unit, family, K, M, sup)
    omega, phi = _solve(K, M, fixed, n_modes, f"FEUnit '{unit.name}' ({family})")
    w, moment = _bending_fine(unit, EI, phi, omega)
    flip = _sign_flips(w)
    phi, w, moment = phi * flip, w * flip, moment * flip
    return {"omega": omega, "shape": w, "moment": moment, "lumped": np.einsum("im,ij,jm->m", phi, Ml, phi),
            "mass": np.einsum("im,ij,jm->m", phi, M, phi)}


def _torsion_modes(unit: FEUnit) -> dict[str, np.ndarray] | None:
    """Torsion modes: the twist is fixed at every support, so each span is solved alone and
    the spans' modes are merged by frequency."""
    n_modes = unit.modes_of("torsion")
    if n_modes == 0:
        return None
    pr = unit.props
    x, _, sup = unit.nodes(unit.torsion_refinement)
    oms, shapes, masses = [], [], []
    for k, L in enumerate(unit.span_lengths):
        ne = sup[k + 1] - sup[k]
        ke, me = torsion_matrices(pr.GJ, pr.torsional_inertia_per_length, L / ne)
        K, M = np.zeros((ne + 1, ne + 1)), np.zeros((ne + 1, ne + 1))
        for e in range(ne):
            K[e:e + 2, e:e + 2] += ke
            M[e:e + 2, e:e + 2] += me
        om, ph = _solve(K, M, [0, ne], min(n_modes, ne - 1), f"FEUnit '{unit.name}' (torsion, span {k + 1})")
        full = np.zeros((x.size, om.size))
        full[sup[k]:sup[k + 1] + 1] = ph
        oms.append(om)
        shapes.append(full)
        masses.append(np.einsum("im,ij,jm->m", ph, M, ph))
    order = np.argsort(np.concatenate(oms), kind="stable")[:n_modes]
    if order.size < n_modes:
        raise ParameterError(f"FEUnit '{unit.name}' (torsion): {n_modes} modes asked, {order.size} available; "
                             f"expected a finer mesh or fewer modes")
    theta = np.hstack(shapes)[:, order]
    theta = theta * _sign_flips(theta)
    return {"omega": np.concatenate(oms)[order], "shape": theta, "moment": np.zeros_like(theta),
            "lumped": np.zeros(n_modes), "mass": np.concatenate(masses)[order]}


FE_CACHE_SIZE = 8  # units whose solved modes a process keeps (a 3-span unit of 60 modes: about 2 MB)
_SOLVED: OrderedDict = OrderedDict()  # FEUnit.value_key() -> its TabulatedModes, the most recent last
_SOLVED_LOCK = threading.Lock()


def fe_modes(unit: FEUnit) -> TabulatedModes:
    """Solve the unit's FE model; vertical, lateral and torsion modes (in that order, each by
    increasing frequency) tabulated on the FE nodes.  The eigenproblems are solved on one
    BLAS thread wherever this is called from, so that the modes are the same bits in a run
    (which builds its layout on one thread) and in a mode file written from them.

    A process solves each unit once (the last :data:`FE_CACHE_SIZE` distinct ones, by
    :meth:`FEUnit.value_key`): a unit equal to one solved before gets a new
    :class:`~maglev_ctrl.guideway.mode_file.TabulatedModes` holding the same arrays and
    splines (the same bits; treat them as read-only), without the assembly, ``eigh`` and
    spline fitting a scenario's unit would otherwise repeat in every simulation."""
    key = unit.value_key()
    with _SOLVED_LOCK:
        hit = _SOLVED.get(key)
        if hit is not None:
            _SOLVED.move_to_end(key)
    if hit is None:
        hit = _solve_unit(unit)
        with _SOLVED_LOCK:
            _SOLVED[key] = hit
            while len(_SOLVED) > FE_CACHE_SIZE:
                _SOLVED.popitem(last=False)
    return copy.copy(hit)


def _solve_unit(unit: FEUnit) -> TabulatedModes:
    """:func:`fe_modes` computed."""
    from ..simulation.blas import single_blas_thread

    x = unit.grid()
    with single_blas_thread():
        parts = {"vertical": _bending_modes(unit, "vertical"), "lateral": _bending_modes(unit, "lateral"),
                 "torsion": _torsion_modes(unit)}
    fam, om, ze, lump = [], [], [], []
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("w", "v", "theta", "My", "Mz")}
    key = {"vertical": ("w", "My"), "lateral": ("v", "Mz"), "torsion": ("theta", None)}
    for f, r in parts.items():
        if r is None:
            continue
        n = r["omega"].size
        fam += [f] * n
        om.append(r["omega"])
        ze.append(np.full(n, unit.props.damping(f)))
        lump.append(r["lumped"])
        for k in cols:
            cols[k].append(r["shape"] if k == key[f][0] else r["moment"] if k == key[f][1] else np.zeros((x.size, n)))
    pr = unit.props
    return TabulatedModes(name=unit.name, length=unit.length, H_g=pr.H_g, mass_per_length=pr.mass_per_length,
                          torsional_inertia_per_length=pr.torsional_inertia_per_length, EI_y=pr.EI_y,
                          EI_z=pr.EI_z, GJ=pr.GJ, x=x, family=tuple(fam),
                          omega=np.concatenate(om), zeta=np.concatenate(ze), lumped_fraction=np.concatenate(lump),
                          **{k: np.hstack(v) for k, v in cols.items()}, source=f"FE unit '{unit.name}'")


def fe_modal_mass(unit: FEUnit) -> dict[str, np.ndarray]:
    """phi^T M phi of every mode of each family on the full FE mass matrix (1 up to
    round-off: ``eigh`` normalises to M); for the tests and for diagnostics."""
    out = {}
    for f in ("vertical", "lateral"):
        r = _bending_modes(unit, f)
        if r is not None:
            out[f] = r["mass"]
    r = _torsion_modes(unit)
    if r is not None:
        out["torsion"] = r["mass"]
    return out



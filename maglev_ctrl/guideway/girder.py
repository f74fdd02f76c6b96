"""The simply supported girder: the analytic mode provider, and moving-load closed forms.

This module implements Sec. 3.1 of the paper (Eqs. 29-33) and the moving-load solution of
Sec. 4.2 (Eqs. 42-45).

Conventions
-----------
* x along the track (direction of travel), y lateral, z vertical **positive downward**
  (SI units throughout).
* Girder vertical deflection ``w`` (positive downward), lateral deflection ``v`` (positive
  +y) and twist ``theta`` about the x axis, as in Eq. (29).
* Each span is a simply supported Euler-Bernoulli beam (vertical and lateral bending) and a
  Saint-Venant torsion bar, with the closed-form frequencies and **mass-normalised** mode
  shapes of Sec. 3.1 (Eq. 30)::

      omega_zn = (n pi)^2 sqrt(E I_y / (rho A L^4)),  phi_zn = sqrt(2/(rho A L)) sin(n pi xi/L)
      omega_yn = (n pi)^2 sqrt(E I_z / (rho A L^4)),  phi_yn = sqrt(2/(rho A L)) sin(n pi xi/L)
      omega_tn =  n pi    sqrt(G J / (rho I_p L^2)),  phi_tn = sqrt(2/(rho I_p L)) sin(n pi xi/L)

  with ``xi`` the local coordinate on the span (0 at its first support).  (Eq. 29c prints
  ``+GJ theta''``; the torsion bar equation is ``rho I_p theta.. + c theta. - GJ theta'' = m_x``,
  which is what Eq. 30c's frequency belongs to.)  Table 4's data give f_z1 = 5.154 Hz and
  f_y1 = 3.945 Hz where the paper prints 5.13 and 3.94 (f_t1 = 37.10 Hz matches 37.1).
  With these shapes
  the modal equations are those of Eq. (33):
  ``q_n'' + 2 zeta_n omega_n q_n' + omega_n^2 q_n = sum_k F_k phi_n(x_k)``.
* Bending moments follow ``M = -EI w''``: with z downward a sagging girder (w > 0 at
  midspan, w'' < 0) has ``M > 0``.  The lateral moment is ``M_z = -EI_z v''`` (positive
  when the girder bows towards +y).  The torque is ``T = GJ theta'``.
* :class:`GirderProperties` is a mode provider of :mod:`maglev_ctrl.guideway.modal`
  (``mode_specs``, ``shape_data``, ``section_shapes``, ``stiffness``): layouts of such spans
  (:mod:`maglev_ctrl.guideway.layout`) and everything that runs on them evaluate the shapes
  through :meth:`GirderProperties.section_shapes`, the one definition of Eq. (30).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ..config.params import ParameterError, Params
from .modal import NUMPY, SECTION_COMPONENT, ModalModel, ModeSpec, Ops, check_family, free_vibration, on_unit

__all__ = [
    "SPAN_FAMILIES",
    "GirderProperties",
    "point_load_static_response",
    "MovingForceResponse",
    "moving_forces_modal_response",
    "eq43_modal_coordinate",
]

SPAN_FAMILIES = ("vertical", "lateral", "torsion")  # the families of the simply supported span
_DISPLACEMENT = {"vertical": "deflection", "lateral": "lateral", "torsion": "twist"}  # recovery quantity


def _check_family(family: str) -> str:
    return check_family(family, SPAN_FAMILIES)


# --------------------------------------------------------------------------- girder
_FLOAT_FIELDS_POSITIVE = ("length", "elastic_modulus", "shear_modulus", "area", "I_y", "I_z", "I_p", "J",
                          "density")
_FRACTION_FIELDS = ("damping_vertical", "damping_lateral", "damping_torsion")
_INT_FIELDS = {"n_modes_vertical": 1, "n_modes_lateral": 0, "n_modes_torsion": 0}  # minimum value
_PARAM_KEY = {"length": "span_length"}  # field name -> key of the 'guideway' parameter section
SPECS_CACHE_SIZE = 16  # girders (by value) and family selections whose mode list a process keeps
_SPECS: OrderedDict = OrderedDict()  # (type, value_key(), families) -> its ModeSpecs, most recent last
_SPECS_LOCK = threading.Lock()


@dataclass(frozen=True)
class GirderProperties:
    """One simply supported girder (Table 4; Sec. 3.1).  All values SI.

    ``length`` L_b (m), ``elastic_modulus`` E and ``shear_modulus`` G (N/m^2), ``area`` A (m^2),
    ``I_y``, ``I_z`` area moments for vertical and lateral bending (m^4), ``I_p`` polar moment
    (the torsional mass inertia per length is ``density * I_p``), ``J`` torsion constant (m^4),
    ``density`` rho_g (kg/m^3), modal damping ratios per family, number of modes per family
    and ``H_g`` the height from the girder centroid to the reaction plate (m, Eq. 29).
    """

    # a coupled segment's window of these spans holds at least two units, a phantom beside
    # a single span (maglev_ctrl.simulation.window.window_floor): one compiled kernel then
    # serves one span and many (the kernel runs a single span without the phantom's shapes)
    shares_window_code = True  # a class attribute, not a field

    length: float
    elastic_modulus: float
    shear_modulus: float
    area: float
    I_y: float
    I_z: float
    I_p: float
    J: float
    density: float
    damping_vertical: float
    damping_lateral: float
    damping_torsion: float
    n_modes_vertical: int
    n_modes_lateral: int
    n_modes_torsion: int
    H_g: float

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS_POSITIVE + _FRACTION_FIELDS + ("H_g",):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is not a number; "
                                     f"expected a real number")
            v = float(v)
            if not math.isfinite(v):
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is not finite; "
                                     f"expected a finite real number")
            if name in _FLOAT_FIELDS_POSITIVE and not v > 0:
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is not positive; "
                                     f"expected a real number > 0 (SI units)")
            if name in _FRACTION_FIELDS and not 0 <= v < 1:
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is outside [0, 1); "
                                     f"expected a modal damping ratio 0 <= zeta < 1")
            object.__setattr__(self, name, v)
        for name, lo in _INT_FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is not an integer; "
                                     f"expected an integer >= {lo}")
            if v < lo:
                raise ParameterError(f"GirderProperties: field '{name}': value {v!r} is too small; "
                                     f"expected an integer >= {lo}")
            object.__setattr__(self, name, int(v))

    # ------------------------------------------------------------ construction
    @classmethod
    def from_params(cls, p: Params | Mapping[str, Any], **overrides: Any) -> "GirderProperties":
        """Build from the ``guideway`` section of a parameter set (``p`` a :class:`Params`, or
        the section mapping itself), then replace fields by ``overrides`` (field names, e.g.
        ``length=30.26, elastic_modulus=6.44e10`` for Table 6; the parameter key
        ``span_length`` is accepted for ``length``).  ``guideway.torsion_coupling`` is a
        coupling option, not a girder property, and is not read here."""
        sec = p.section("guideway") if isinstance(p, Params) else dict(p)
        names = [f.name for f in fields(cls)]
        alias = {v: k for k, v in _PARAM_KEY.items()}
        overrides = {alias.get(k, k): v for k, v in overrides.items()}
        for k in overrides:
            if k not in names:
                raise ParameterError(f"GirderProperties.from_params: override '{k}' (value {overrides[k]!r}) is "
                                     f"not a field; expected one of {names}")
        kw = {}
        for name in names:
            if name in overrides:
                kw[name] = overrides[name]
                continue
            key = _PARAM_KEY.get(name, name)
            if key not in sec:
                raise ParameterError(f"GirderProperties.from_params: parameter 'guideway.{key}' is missing; "
                                     f"expected it in the guideway section")
            kw[name] = sec[key]
        return cls(**kw)

    # ------------------------------------------------------------ derived
    @property
    def mass_per_length(self) -> float:
        """rho_g A (kg/m)."""
        return self.density * self.area

    @property
    def torsional_inertia_per_length(self) -> float:
        """rho_g I_p (kg m^2/m), the mass inertia of Eq. (29c)."""
        return self.density * self.I_p

    @property
    def EI_y(self) -> float:
        """Vertical bending stiffness E I_y (N m^2)."""
        return self.elastic_modulus * self.I_y

    @property
    def EI_z(self) -> float:
        """Lateral bending stiffness E I_z (N m^2)."""
        return self.elastic_modulus * self.I_z

    @property
    def GJ(self) -> float:
        """Torsional stiffness G J (N m^2)."""
        return self.shear_modulus * self.J

    def n_modes(self, family: str) -> int:
        """Number of modes of a family ('vertical', 'lateral' or 'torsion')."""
        return getattr(self, f"n_modes_{_check_family(family)}")

    def damping(self, family: str) -> float:
        """Modal damping ratio zeta of a family (Eq. 33)."""
        return getattr(self, f"damping_{_check_family(family)}")

    @staticmethod
    def _n(n: Any) -> np.ndarray:
        arr = np.asarray(n)
        if arr.dtype.kind not in "iu" or np.any(arr < 1):
            raise ParameterError(f"mode number {n!r} is not a positive integer; expected n = 1, 2, ...")
        return arr.astype(float)

    def omega_vertical(self, n: Any) -> Any:
        """omega_zn = (n pi)^2 sqrt(E I_y / (rho A L^4)) in rad/s (Eq. 30a); n scalar or array."""
        return (np.pi * self._n(n)) ** 2 * math.sqrt(self.EI_y / (self.mass_per_length * self.length ** 4))

    def omega_lateral(self, n: Any) -> Any:
        """omega_yn = (n pi)^2 sqrt(E I_z / (rho A L^4)) in rad/s (Eq. 30b)."""
        return (np.pi * self._n(n)) ** 2 * math.sqrt(self.EI_z / (self.mass_per_length * self.length ** 4))

    def omega_torsion(self, n: Any) -> Any:
        """omega_thetan = n pi sqrt(G J / (rho I_p L^2)) in rad/s (Eq. 30c)."""
        return np.pi * self._n(n) * math.sqrt(self.GJ / (self.torsional_inertia_per_length * self.length ** 2))

    def omega(self, family: str, n: Any) -> Any:
        """Natural circular frequency of mode n of a family (rad/s)."""
        return getattr(self, f"omega_{_check_family(family)}")(n)

    def frequency(self, family: str, n: Any) -> Any:
        """Natural frequency f = omega / (2 pi) in Hz (Table 4, last row)."""
        return self.omega(family, n) / (2 * np.pi)

    def shape_coefficient(self, family: str) -> float:
        """Amplitude of the mass-normalised sine shapes: sqrt(2/(rho A L)) for bending,
        sqrt(2/(rho I_p L)) for torsion (Eq. 30)."""
        m = self.torsional_inertia_per_length if _check_family(family) == "torsion" else self.mass_per_length
        return math.sqrt(2.0 / (m * self.length))

    # ------------------------------------------------------------ mode provider (guideway.modal)
    def value_key(self) -> tuple:
        """A hashable value identity of the girder: its fields, the floats by their bits
        (``float.hex``), so that girders with the same key have the same modes bit for bit."""
        return tuple(v.hex() if isinstance(v, float) else v for v in (getattr(self, f.name) for f in fields(self)))

    def mode_specs(self, families: Sequence[str] = SPAN_FAMILIES) -> tuple[ModeSpec, ...]:
        """The span's modes of the asked families, family by family, n = 1, 2, ...  A process
        computes them once per girder value and family selection (the last
        :data:`SPECS_CACHE_SIZE`; every run of a layout asks for them, a sweep's runs for the
        same ones)."""
        key = (type(self), self.value_key(), tuple(families))
        with _SPECS_LOCK:
            hit = _SPECS.get(key)
            if hit is not None:
                _SPECS.move_to_end(key)
                return hit
        specs = tuple(ModeSpec(fam, float(self.omega(fam, n)), self.damping(fam), n)
                      for fam in SPAN_FAMILIES if fam in families for n in range(1, self.n_modes(fam) + 1))
        with _SPECS_LOCK:
            _SPECS[key] = specs
            while len(_SPECS) > SPECS_CACHE_SIZE:
                _SPECS.popitem(last=False)
        return specs

    def shape_data(self) -> np.ndarray:
        """Runtime coefficients of the shapes: the bending and torsion amplitudes (Eq. 30)."""
        return np.array([self.shape_coefficient("vertical"), self.shape_coefficient("torsion")])

    @staticmethod
    def section_shapes(ops: Ops, xi: Any, length: Any, data: Any, specs: Sequence[ModeSpec],
                       orders: Sequence[int]) -> dict[int, tuple[list, list, list]]:
        """THE definition of the simply supported span's mass-normalised shapes (Eq. 30):
        ``c sin(n pi xi / L)`` and its xi-derivatives, in the section component of the
        mode's family (w vertical, v lateral, theta torsion), ``c = data[0]`` for bending and
        ``data[1]`` for torsion.  ``sin(n a)`` and ``cos(n a)`` come from the recurrence
        ``sin((n+1)a) = sin(na)cos(a) + cos(na)sin(a)``: two trigonometric calls per point
        whatever the number of modes.  Unmasked (the layout's locator masks)."""
        k1 = math.pi / length
        a = k1 * xi
        s1, c1 = ops.sin(a), ops.cos(a)
        nmax = max([sp.label for sp in specs], default=0)
        sn, cn = [s1], [c1]
        for _ in range(1, nmax):
            sn.append(sn[-1] * c1 + cn[-1] * s1)
            cn.append(cn[-1] * c1 - sn[-2] * s1)
        out = {o: ([], [], []) for o in orders}
        for sp in specs:
            comp = SECTION_COMPONENT[sp.family]
            c = data[1] if sp.family == "torsion" else data[0]
            kn = sp.label * k1
            value = {0: lambda: c * sn[sp.label - 1], 1: lambda: c * kn * cn[sp.label - 1],
                     2: lambda: -c * kn * kn * sn[sp.label - 1]}
            for o in orders:
                for j in range(3):
                    out[o][j].append(value[o]() if j == comp else None)
        return out

    def stiffness(self) -> dict[str, float]:
        """Section stiffnesses for moment and torque recovery (N m^2)."""
        return {"EI_y": self.EI_y, "EI_z": self.EI_z, "GJ": self.GJ}

    def structure_key(self) -> tuple[int, int, int]:
        """What the compiled shape code depends on: the mode counts per family."""
        return (self.n_modes_vertical, self.n_modes_lateral, self.n_modes_torsion)

    def shapes_local(self, xi: Any, family: str, n_modes: int | None = None, masked: bool = True
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi, dphi/dx, d2phi/dx2) of modes 1..n_modes of one family at local positions
        ``xi`` (m from the first support), shape ``(len(xi), n_modes)``; zero outside
        ``0 <= xi < L`` unless ``masked=False``.  Evaluates :meth:`section_shapes`."""
        _check_family(family)
        n_modes = self.n_modes(family) if n_modes is None else int(n_modes)
        xi = NUMPY.column(xi)
        specs = [ModeSpec(family, 0.0, 0.0, n) for n in range(1, n_modes + 1)]
        res = self.section_shapes(NUMPY, xi, self.length, self.shape_data(), specs, (0, 1, 2))
        on = on_unit(xi, 0.0, self.length) if masked else 1.0
        comp = SECTION_COMPONENT[family]
        phi, d1, d2 = (NUMPY.hstack(res[o][comp], xi.size) * np.reshape(on, (-1, 1)) for o in (0, 1, 2))
        return phi, d1, d2

    # ------------------------------------------------------------ statics
    def static_response_modal(self, x: Any, positions: Any, forces: Any, n_modes: int | None = None
                              ) -> tuple[np.ndarray, np.ndarray]:
        """Modal quasi-static deflection w(x) and bending moment M(x) = -EI_y w''(x) under
        vertical point loads at local positions (the span alone, ``n_modes`` vertical modes);
        compare :func:`point_load_static_response`."""
        a, F = _loads(positions, forces)
        props = self if n_modes is None else replace(self, n_modes_vertical=int(n_modes))
        model = ModalModel([props], [0.0], ("vertical",))
        q = model.static_coordinates(a, F)
        _, w = model.recovery_rows(0, x, "deflection")
        _, M = model.recovery_rows(0, x, "bending_moment")
        return w @ q, M @ q


def _loads(positions: Any, forces: Any) -> tuple[np.ndarray, np.ndarray]:
    a = np.atleast_1d(np.asarray(positions, dtype=float))
    F = np.broadcast_to(np.atleast_1d(np.asarray(forces, dtype=float)), a.shape).copy()
    if a.ndim != 1:
        raise ParameterError(f"load positions {positions!r} are not a 1-D sequence; expected one position per load")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(F))):
        raise ParameterError(f"load positions {positions!r} or forces {forces!r} are not finite; expected finite "
                             f"numbers")
    return a, F


def point_load_static_response(props: GirderProperties, positions: Any, forces: Any, x: Any
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Exact Euler-Bernoulli static deflection and bending moment of a simply supported beam
    under vertical point loads (closed form, superposed).

    For one load P at a (b = L - a)::

        w(x) = P b x (L^2 - b^2 - x^2) / (6 L EI)                    for x <= a
        w(x) = P a (L - x) (L^2 - a^2 - (L - x)^2) / (6 L EI)        for x >= a
        M(x) = P b x / L  (x <= a),  P a (L - x) / L  (x >= a)       (sagging positive)

    ``positions`` are local (0..L), ``forces`` N positive downward, ``x`` local evaluation
    points.  Returns ``(w, M)`` with the shape of ``x``.  Loads outside [0, L] carry nothing.
    """
    a, F = _loads(positions, forces)
    L, EI = props.length, props.EI_y
    x = np.atleast_1d(np.asarray(x, dtype=float))
    on = (a >= 0) & (a <= L)
    a, F = a[on], F[on]
    X, A = x[:, None], a[None, :]
    B = L - A
    left = X <= A
    w = np.where(left, B * X * (L ** 2 - B ** 2 - X ** 2), A * (L - X) * (L ** 2 - A ** 2 - (L - X) ** 2))
    M = np.where(left, B * X, A * (L - X)) / L
    inside = ((x >= 0) & (x <= L))[:, None]
    return (w * inside / (6 * L * EI)) @ F, (M * inside) @ F


# --------------------------------------------------------------------------- moving loads
def _forced_from_rest(P: np.ndarray, w: np.ndarray, zeta: np.ndarray, wbar: np.ndarray, psi: np.ndarray,
                      s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Response of q'' + 2 zeta w q' + w^2 q = P sin(wbar s + psi) from rest at s = 0.

    Broadcasting arrays.  Particular solution plus the homogeneous solution that cancels its
    initial state (closed-form Duhamel integral of a sine).  The undamped resonant case
    (zeta = 0, wbar = w) uses the secular limit P/(2 w^2) [cos(psi) sin(w s) - w s cos(w s + psi)].
    """
    det = w ** 2 - wbar ** 2
    c = 2 * zeta * w * wbar
    D = det ** 2 + c ** 2
    resonant = D <= (1e-8 * w ** 2) ** 2
    Dsafe = np.where(resonant, 1.0, D)
    ph = wbar * s + psi
    qp = P * (det * np.sin(ph) - c * np.cos(ph)) / Dsafe
    vp = P * wbar * (det * np.cos(ph) + c * np.sin(ph)) / Dsafe
    qp0 = P * (det * np.sin(psi) - c * np.cos(psi)) / Dsafe
    vp0 = P * wbar * (det * np.cos(psi) + c * np.sin(psi)) / Dsafe
    qh, vh, _ = free_vibration(-qp0, -vp0, w, zeta, s)
    q, v = qp + qh, vp + vh
    if np.any(resonant):
        qr = P / (2 * w ** 2) * (np.cos(psi) * np.sin(w * s) - w * s * np.cos(w * s + psi))
        vr = P / (2 * w ** 2) * (np.cos(psi) * w * np.cos(w * s) - w * np.cos(w * s + psi)
                                 + w * w * s * np.sin(w * s + psi))
        q, v = np.where(resonant, qr, q), np.where(resonant, vr, v)
    return q, v


@dataclass(frozen=True)
class MovingForceResponse:
    """Modal response to moving constant forces on one span (:func:`moving_forces_modal_response`).

    ``q``, ``qdot``, ``qddot``: (n_t, n_modes) mass-normalised modal coordinates of ``family``
    (modes 1..n_modes of ``props``), ``t`` the times (s)."""

    props: GirderProperties
    family: str
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray

    def _recover(self, data: np.ndarray, xi: Any, quantity: str) -> np.ndarray:
        props = replace(self.props, **{f"n_modes_{self.family}": self.q.shape[1]})
        model = ModalModel([props], [0.0], (self.family,))
        _, rows = model.recovery_rows(0, np.atleast_1d(np.asarray(xi, float)), quantity)
        out = data @ rows.T
        return out[:, 0] if np.ndim(xi) == 0 else out

    def deflection(self, xi: Any) -> np.ndarray:
        """Displacement history at local positions xi: (n_t,) for a scalar, else (n_t, n_x).
        (w for 'vertical', v for 'lateral', theta for 'torsion'.)"""
        return self._recover(self.q, xi, _DISPLACEMENT[self.family])

    def velocity(self, xi: Any) -> np.ndarray:
        return self._recover(self.qdot, xi, _DISPLACEMENT[self.family])

    def acceleration(self, xi: Any) -> np.ndarray:
        return self._recover(self.qddot, xi, _DISPLACEMENT[self.family])

    def bending_moment(self, xi: Any) -> np.ndarray:
        """-EI w'' (vertical; -EI_z v'' lateral) history at xi."""
        return self._recover(self.q, xi, "lateral_moment" if self.family == "lateral" else "bending_moment")

    @property
    def midspan_deflection(self) -> np.ndarray:
        return self.deflection(0.5 * self.props.length)


def moving_forces_modal_response(props: GirderProperties, forces: Any, offsets: Any, speed: float, t: Any,
                                 n_modes: int | None = None, damped: bool = True,
                                 family: str = "vertical") -> MovingForceResponse:
    """Exact modal response of one simply supported span to constant forces moving at ``speed``.

    Solves, for n = 1..n_modes and from rest at t = 0 (Eq. 33 with constant loads, Eq. 42),
    ``q_n'' + 2 zeta omega_n q_n' + omega_n^2 q_n = sum_k P_k phi_n(x_k(t))`` with
    ``x_k(t) = V t - offset_k`` and force k acting only while ``0 <= x_k <= L``.

    Each load gives a sine forcing ``P_k c_n sin(wbar_n (t - t_k))``, ``wbar_n = n pi V / L``,
    on ``t_k <= t <= t_k + L/V`` (``t_k = offset_k / V``; a load already on the span at t = 0
    is applied suddenly there).  The forced phase uses the closed-form Duhamel integral of a
    sine from rest; after the load leaves, the mode decays freely from its exit state.  The
    loads superpose.  ``damped=False`` sets zeta = 0; the result then equals Eq. (43).

    ``forces`` N (down + for 'vertical'; N m torques for 'torsion'), ``offsets`` m, ``speed``
    m/s > 0, ``t`` s (any order).  ``family`` picks the omegas, zetas and shape amplitude.
    """
    _check_family(family)
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ParameterError(f"moving_forces_modal_response: speed {speed!r}; expected a speed > 0 in m/s")
    d, P = _loads(offsets, forces)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    n_modes = props.n_modes(family) if n_modes is None else int(n_modes)
    n = np.arange(1, n_modes + 1)
    w = np.asarray(props.omega(family, n), dtype=float)[None, :]
    zeta = np.full_like(w, props.damping(family) if damped else 0.0)
    wbar = (n * np.pi * speed / props.length)[None, :]
    c = props.shape_coefficient(family)
    T = props.length / speed
    tt = t[:, None]
    q = np.zeros((t.size, n_modes))
    v = np.zeros_like(q)
    force = np.zeros_like(q)
    for dk, Pk in zip(d, P):
        tk = dk / speed
        t_end = tk + T
        if t_end <= 0 or Pk == 0:
            continue
        t_start = max(tk, 0.0)
        psi = wbar * (t_start - tk)
        amp = Pk * c
        s_end = t_end - t_start
        on = (tt >= t_start) & (tt <= t_end)
        after = tt > t_end
        s = np.where(on, tt - t_start, 0.0)
        qf, vf = _forced_from_rest(amp, w, zeta, wbar, psi, s)
        qe, ve = _forced_from_rest(amp, w, zeta, wbar, psi, np.full_like(w, s_end))
        sa = np.where(after, tt - t_end, 0.0)
        qa, va, _ = free_vibration(qe, ve, w, zeta, sa)
        q += np.where(on, qf, 0.0) + np.where(after, qa, 0.0)
        v += np.where(on, vf, 0.0) + np.where(after, va, 0.0)
        force += np.where(on, amp * np.sin(wbar * s + psi), 0.0)
    a = force - 2 * zeta * w * v - w ** 2 * q
    return MovingForceResponse(props, family, t, q, v, a)


def eq43_modal_coordinate(props: GirderProperties, p: float, spacing: float, n_loads: int, speed: float,
                          t: Any, n: int) -> np.ndarray:
    """Eq. (43) as printed, with the erratum that both sums start at k = 0 (PAPER-NOTES 4).

    Undamped modal coordinate of ``w = sum q_n sin(n pi x / L)`` (NOT mass-normalised) for
    ``n_loads`` equal loads ``p`` at spacing ``d_v`` entering the span at t = k d_v / V::

        q_n(t) = 2 p / (rho A omega_n^2 L) / (1 - beta_n^2)
                 * sum_{k=0}^{N-1} [Lambda(t - k d/V) + (-1)^(n+1) Lambda(t - k d/V - L/V)]
        Lambda(t) = [sin(wbar_n t) - beta_n sin(omega_n t)] H(t),  wbar_n = n pi V / L,
        beta_n = wbar_n / omega_n.

    The mass-normalised coordinate is ``q_n / sqrt(2 / (rho A L))``.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    L, m = props.length, props.mass_per_length
    w = float(props.omega_vertical(n))
    wbar = n * np.pi * speed / L
    beta = wbar / w

    def lam(tau: np.ndarray) -> np.ndarray:
        return (np.sin(wbar * tau) - beta * np.sin(w * tau)) * (tau >= 0)

    total = np.zeros_like(t)
    for k in range(n_loads):
        tk = k * spacing / speed
        total += lam(t - tk) + (-1) ** (n + 1) * lam(t - tk - L / speed)
    return 2 * p / (m * w ** 2 * L) / (1 - beta ** 2) * total

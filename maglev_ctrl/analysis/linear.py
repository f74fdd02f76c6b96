"""Linear analysis of the vehicle with python-control: named state-space models, poles
with mode labels, rail-input frequency responses and levitation-loop stability margins.

All matrices come from the exact CasADi Jacobians of :mod:`maglev_ctrl.vehicle`.

Loop breaking.  Each loop's applied voltage is ``g_k v_ctrl,k + v_ext,k``.  Breaking
loop *k* (``g_k = 0``, the others closed) at the voltage gives the plant+controller
transfer ``G_k = v_ctrl,k / v_ext,k``; the loop transfer in python-control's negative
feedback convention is ``L_k = -G_k``, so that the closed loop is ``1 + L_k`` and a
gain ``kappa`` in the loop gives ``1 + kappa L_k``.  The levitation plant is open-loop
unstable, so a loop has a *lower* and an *upper* gain margin: the gain range around 1
for which the vehicle stays stable.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Iterable, Sequence

import control
import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from ..vehicle.model import VehicleModel, build_vehicle, controller_matrices
from ..simulation.channels import per_rail_unit

__all__ = [
    "Pole", "LoopMargins", "DiskMargin", "CommonGainMargin", "StabilityReport", "common_gain_margin",
    "statespace", "closed_loop", "open_loop", "all_loops_open", "plant", "controller",
    "pc_name", "poles", "loop_margins", "disk_margin", "stability_report", "rail_frequency_response",
    "FrequencyResponse", "ModalResponse", "one_blas_thread", "DISK_GRID_RAD_S", "DISK_REFINE_POINTS",
    "disk_margin_refine_grid",
]


def one_blas_thread(fun):
    """Decorator: run ``fun`` with one BLAS thread.  Scans and studies solve many
    eigenproblems of a few hundred states, for which one thread is the fastest, and several
    threads per process slow a shared machine down by an order of magnitude (measured 4.2 s
    against 0.17 s for one 270-state ``eigvals`` at load 18 on 2 cores)."""
    import functools

    @functools.wraps(fun)
    def wrapped(*args, **kw):
        from ..simulation.blas import single_blas_thread

        with single_blas_thread():
            return fun(*args, **kw)

    return wrapped


def pc_name(name: str) -> str:
    """python-control forbids '.' in input/output names: ``bogie2.sensor3.gap`` is
    labelled ``bogie2_sensor3_gap`` there (state names keep their dots)."""
    return name.replace(".", "_")


_DOF_LABEL = {"y": "lateral", "z": "heave", "roll": "roll", "pitch": "pitch", "yaw": "yaw"}


# --------------------------------------------------------------------------- models
def statespace(model: VehicleModel, loop_gain: Sequence[float] | float = 1.0,
               inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
               name: str | None = None) -> control.StateSpace:
    """The vehicle as a named ``control.StateSpace`` (rigid track unless rail inputs are driven).

    ``inputs``/``outputs`` select signals by name (default: all).
    """
    A, B, C, D = model.linearize(loop_gain)
    iu = model.index(inputs, "inputs") if inputs is not None else list(range(model.n_inputs))
    iy = model.index(outputs, "outputs") if outputs is not None else list(range(model.n_outputs))
    return control.ss(A, B[:, iu], C[iy, :], D[np.ix_(iy, iu)],
                      states=list(model.state_names), inputs=[pc_name(model.input_names[i]) for i in iu],
                      outputs=[pc_name(model.output_names[i]) for i in iy], name=name or f"vehicle{model.kind}")


def closed_loop(model: VehicleModel | None = None, **kw) -> control.StateSpace:
    """All levitation loops closed (the running vehicle)."""
    model = model or build_vehicle()
    return statespace(model, 1.0, name=f"vehicle{model.kind}_closed", **kw)


def _loop_index(model: VehicleModel, loop: str | int) -> int:
    loops = model.loop_names()
    if isinstance(loop, int):
        if not 0 <= loop < len(loops):
            raise KeyError(f"loop index {loop} out of range 0..{len(loops) - 1}")
        return loop
    if loop not in loops:
        raise KeyError(f"{model.kind} vehicle has no loop {loop!r}; loops are {loops[0]!r} ... {loops[-1]!r}")
    return loops.index(loop)


def open_loop(model: VehicleModel, loop: str | int) -> control.StateSpace:
    """Loop transfer ``L_k(s)`` (negative-feedback convention) of one loop broken at its
    voltage, all others closed.  Input ``<loop>.voltage``, output ``<loop>.voltage_ctrl``
    with the sign flipped, so that ``feedback(L, 1)`` restores the closed loop."""
    k = _loop_index(model, loop)
    g = np.ones(model.n_loops)
    g[k] = 0.0
    name = model.loop_names()[k]
    G = statespace(model, g, inputs=[f"{name}.voltage"], outputs=[f"{name}.voltage_ctrl"])
    return control.ss(G.A, G.B, -G.C, -G.D, states=list(model.state_names), inputs=[pc_name(f"{name}.voltage")],
                      outputs=[pc_name(f"minus_{name}.voltage_ctrl")], name=pc_name(f"L_{name}"))


def all_loops_open(model: VehicleModel) -> control.StateSpace:
    """MIMO loop transfer (n_loops x n_loops) with every loop broken at its voltage."""
    names = model.loop_names()
    G = statespace(model, 0.0, inputs=[f"{n}.voltage" for n in names], outputs=[f"{n}.voltage_ctrl" for n in names])
    return control.ss(G.A, G.B, -G.C, -G.D, states=list(model.state_names),
                      inputs=[pc_name(f"{n}.voltage") for n in names],
                      outputs=[pc_name(f"minus_{n}.voltage_ctrl") for n in names], name="L_all")


def plant(model: VehicleModel) -> control.StateSpace:
    """The bare plant: bodies and magnet currents, no controller.  Inputs: rail signals and
    loop voltages; outputs: every output that does not involve the controller."""
    A, B, C, D = model.linearize(0.0)
    n_plant = model.state_names.index(f"{model.loop_names()[0]}.obs1")
    Cobs = C[:, n_plant:]
    keep = [i for i, n in enumerate(model.output_names)
            if not np.any(Cobs[i]) and not n.endswith(".voltage_ctrl")]
    # with all loop gains 0 the applied voltage is the external input itself
    return control.ss(A[:n_plant, :n_plant], B[:n_plant], C[np.ix_(keep, range(n_plant))], D[keep],
                      states=list(model.state_names[:n_plant]), inputs=[pc_name(n) for n in model.input_names],
                      outputs=[pc_name(model.output_names[i]) for i in keep], name=f"plant{model.kind}")


def controller(model: VehicleModel) -> control.StateSpace:
    """The UTM controllers alone (block diagonal): inputs ``<loop>.gap_ddot`` and
    ``<loop>.gap`` (what the observer reads), output ``<loop>.voltage_ctrl`` (Eqs. 27-28)."""
    A_s, L_s, c, k1 = controller_matrices(model.params)
    n = model.n_loops
    A = np.kron(np.eye(n), A_s)
    B = np.kron(np.eye(n), L_s)
    C = np.kron(np.eye(n), c[None, :])
    D = np.kron(np.eye(n), np.array([[k1, 0.0]]))
    loops = model.loop_names()
    return control.ss(A, B, C, D, states=[f"{l}.obs{m + 1}" for l in loops for m in range(5)],
                      inputs=[pc_name(f"{l}.{q}") for l in loops for q in ("gap_ddot", "gap")],
                      outputs=[pc_name(f"{l}.voltage_ctrl") for l in loops], name="utm_controller")


# --------------------------------------------------------------------------- poles
@dataclass(frozen=True)
class Pole:
    re: float
    im: float
    freq_hz: float  # |lambda| / 2 pi (undamped natural frequency)
    damping: float  # -re / |lambda|
    label: str
    participation: tuple[tuple[str, float], ...]  # top groups and their share (0..1)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["participation"] = [list(p) for p in self.participation]
        return d


def _state_group(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 3 and parts[0].startswith("span") and parts[2] in ("q", "q_dot"):
        # a girder mode (maglev_ctrl.analysis.coupled): span1.vertical3.q -> span1 vertical 3
        fam = parts[1].rstrip("0123456789")
        return f"{parts[0]} {fam} {parts[1][len(fam):]}"
    if len(parts) == 2 and parts[0] in ("cabin",) or parts[0].startswith("bogie") and len(parts) == 2:
        body, d = parts
        d = d.removesuffix("_dot")
        if d in _DOF_LABEL:
            return f"{body} {_DOF_LABEL[d]}"
    if len(parts) == 3 and ".loop" in name:
        return f"loop:{parts[0]}.{parts[1]}"
    return name


def _pattern(v: np.ndarray, idx: list[int]) -> str:
    """Relative phase of the components ``idx`` of a mode shape: ``+`` in phase with the
    largest, ``-`` in opposition (a collective mode of equal bodies or loops is named by it)."""
    c = v[idx]
    ref = c[int(np.argmax(np.abs(c)))]
    return " ".join("+" if (x * np.conj(ref)).real >= 0 else "-" for x in c)


_DOF_STATE = {label: state for state, label in _DOF_LABEL.items()}


def _mechanical_label(ug: list[str], s: np.ndarray, v: np.ndarray, states: list[str]) -> str:
    """One body DOF when it holds half the mode, else the DOF shared by several bogies with
    their phase pattern, else 'mixed'."""
    order = [i for i in np.argsort(-s) if not ug[i].startswith("loop:")]
    g1 = ug[order[0]]
    if s[order[0]] >= 0.5:
        return g1
    body, dof = g1.split(" ", 1) if " " in g1 else (g1, "")
    same = [i for i in order if ug[i].endswith(f" {dof}") and ug[i].startswith("bogie")
            and s[i] >= 0.25 * s[order[0]]]
    if dof in _DOF_STATE and body.startswith("bogie") and len(same) > 1 and sum(s[i] for i in same) >= 0.5:
        bodies = sorted(ug[i].split(" ")[0] for i in same)
        idx = [states.index(f"{b}.{_DOF_STATE[dof]}") for b in bodies]
        return f"bogies {'+'.join(b.removeprefix('bogie') for b in bodies)} {dof} ({_pattern(v, idx)})"
    return f"mixed: {g1} + {ug[order[1]]}" if len(order) > 1 else g1


def _loop_label(ug: list[str], s: np.ndarray, v: np.ndarray | None = None, states: list[str] | None = None) -> str:
    """Name the loops that carry a loop-dominated mode: one loop; the loops of one bogie
    with the phase pattern of their currents; or, spread over several bogies, 'mixed'."""
    lp = [(s[i], ug[i][5:]) for i in range(len(ug)) if ug[i].startswith("loop:")]
    top = max(val for val, _ in lp)
    main = sorted(n for val, n in lp if val >= 0.5 * top)
    bogies = sorted({n.split(".")[0] for n in main})
    if len(main) == 1:
        return f"levitation loop {main[0]}"
    pat = f" ({_pattern(v, [states.index(f'{n}.current') for n in main])})" if v is not None else ""
    if len(bogies) == 1:
        return f"levitation loops {bogies[0]}{pat}"
    return f"mixed levitation loops {'+'.join(b.removeprefix('bogie') for b in bogies).join(('bogies ', ''))}"


def _mode_label(ug: list[str], s: np.ndarray, v: np.ndarray, states: list[str]) -> str:
    loop_total = sum(s[i] for i, gname in enumerate(ug) if gname.startswith("loop:"))
    mech = [i for i in np.argsort(-s) if not ug[i].startswith("loop:")]
    if mech and s[mech[0]] >= loop_total:
        return _mechanical_label(ug, s, v, states)
    label = _loop_label(ug, s, v, states)
    if mech and s[mech[0]] >= 0.2 * loop_total:
        label += f" + {ug[mech[0]]}"
    return label


def _mark_repeated(labels: list[str], oscillatory: list[bool]) -> list[str]:
    """A label shared by several oscillatory modes does not identify one: say 'mixed'."""
    from collections import Counter

    n = Counter(lab for lab, osc in zip(labels, oscillatory) if osc)
    return [lab if n[lab] <= 1 or lab.startswith("mixed") else f"mixed: {lab}" for lab in labels]


def poles(model: VehicleModel | None = None, loop_gain: Sequence[float] | float = 1.0) -> list[Pole]:
    """Closed-loop poles sorted by frequency, each with a mode label from participation factors.

    The participation of state i in mode k is ``|w_ik v_ik|`` (left and right
    eigenvectors), summed over the states of a group (a body DOF: position and velocity;
    a levitation loop: current and observer).  A label names one mode: the body DOF that
    holds at least half of it (``cabin heave``); a DOF shared by several bogies with the
    relative phases of their motion (``bogies 1+2+3+4 yaw (+ - - +)``); for a mode
    dominated by loop states, the loop or the loops of one bogie with the phases of their
    currents.  Anything else, and a label that would be shared by several modes, starts
    with ``mixed``.
    """
    model = model or build_vehicle()
    A = model.linearize(loop_gain)[0]
    w, vl, vr = sla.eig(A, left=True, right=True)
    P = np.abs(vl.conj() * vr)
    P = P / P.sum(axis=0, keepdims=True)
    states = list(model.state_names)
    groups = [_state_group(n) for n in states]
    ug = sorted(set(groups))
    G = np.zeros((len(ug), len(groups)))
    for i, gname in enumerate(groups):
        G[ug.index(gname), i] = 1.0
    share = G @ P
    out = []
    for k in np.argsort(np.abs(w) + 1e-9 * np.sign(w.imag)):
        lam = w[k]
        s = share[:, k]
        top = np.argsort(-s)[:3]
        label = _mode_label(ug, s, vr[:, k], states)
        mag = abs(lam)
        if abs(lam.imag) <= 1e-9 * mag:
            lam = complex(lam.real, 0.0)
        out.append(Pole(float(lam.real), float(lam.imag), mag / (2 * math.pi),
                        float(-lam.real / mag) if mag > 0 else 1.0, label,
                        tuple((ug[i].replace("loop:", "loop "), round(float(s[i]), 4)) for i in top)))
    labels = _mark_repeated([p.label for p in out], [p.im > 0 for p in out])
    return [dataclasses.replace(p, label=lab) for p, lab in zip(out, labels)]


def find_mode(pole_list: Iterable[Pole], label: str) -> Pole:
    """The oscillatory pole (im > 0) with the given label and the largest share."""
    cands = [p for p in pole_list if p.label == label and p.im > 0]
    if not cands:
        raise LookupError(f"no oscillatory mode labelled {label!r}")
    return max(cands, key=lambda p: p.participation[0][1])


# --------------------------------------------------------------------------- frequency responses
class ModalResponse:
    """Fast exact evaluation of C (sI - A)^-1 B + D through the eigen-decomposition of A."""

    def __init__(self, A, B, C, D):
        w, V = np.linalg.eig(A)
        cond = np.linalg.cond(V)
        self.direct = cond > 1e10
        self.A, self.B, self.C, self.D = A, B, C, D
        self.w = w
        if not self.direct:
            self.CV = C @ V
            self.VB = np.linalg.solve(V, B)

    def __call__(self, s: complex) -> np.ndarray:
        if self.direct:
            n = self.A.shape[0]
            return self.C @ np.linalg.solve(s * np.eye(n) - self.A, self.B) + self.D
        return (self.CV / (s - self.w)) @ self.VB + self.D

    def many(self, omega: np.ndarray, chunk: int = 512) -> np.ndarray:
        """Responses at ``j omega`` for many frequencies: array (n_freq, n_out, n_in)."""
        omega = np.asarray(omega, float)
        if self.direct:
            return np.array([self(1j * om) for om in omega])
        out = []
        for a in range(0, len(omega), chunk):
            r = 1.0 / (1j * omega[a:a + chunk, None] - self.w[None, :])  # (f, n)
            out.append(np.einsum("on,fn,ni->foi", self.CV, r, self.VB) + self.D[None])
        return np.concatenate(out)


@dataclass(frozen=True)
class FrequencyResponse:
    """Complex frequency response ``H[f, output]`` for one rail-input pattern."""

    freq_hz: np.ndarray
    outputs: tuple[str, ...]
    response: np.ndarray  # shape (n_freq, n_outputs)
    input_description: str
    units: tuple[str, ...]

    def magnitude(self, output: str) -> np.ndarray:
        return np.abs(self.response[:, self.outputs.index(output)])

    def phase_deg(self, output: str) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.response[:, self.outputs.index(output)])))

    def plot(self, outputs: Sequence[str] | None = None):
        import matplotlib.pyplot as plt

        outputs = list(outputs or self.outputs)
        fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
        for o in outputs:
            ax1.loglog(self.freq_hz, self.magnitude(o), label=f"{o} [{self.units[self.outputs.index(o)]}]")
            ax2.semilogx(self.freq_hz, self.phase_deg(o))
        ax1.set_ylabel("magnitude")
        ax1.set_title(f"response to {self.input_description}")
        ax1.legend(fontsize=7)
        ax2.set_ylabel("phase [deg]")
        ax2.set_xlabel("frequency [Hz]")
        for a in (ax1, ax2):
            a.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        return fig

    def to_pandas(self):
        import pandas as pd

        cols = {"freq_hz": self.freq_hz}
        for i, o in enumerate(self.outputs):
            cols[f"{o}.mag"] = np.abs(self.response[:, i])
            cols[f"{o}.phase_deg"] = np.degrees(np.angle(self.response[:, i]))
        return pd.DataFrame(cols)


def rail_frequency_response(model: VehicleModel, outputs: Sequence[str], freq_hz: Sequence[float],
                            pattern: str = "heave", speed: float | None = None,
                            side: str = "both") -> FrequencyResponse:
    """Response of named outputs to a unit vertical rail displacement.

    ``pattern = "heave"`` moves the rail under every magnet and sensor by the same
    ``z_r(t)``; with ``speed`` (m/s) each point sees the rail profile with the delay of
    its position along the vehicle (a point ahead of the centre meets it earlier; a
    travelling wave: the input is then a unit-amplitude irregularity of wavelength V/f).
    Sensors get ``z_r``, ``j w z_r`` and ``(j w)^2 z_r``.  ``side`` selects ``"both"``
    plates, the ``"right"`` (+y) or the ``"left"`` one (3D only), as in the time
    simulation (:func:`maglev_ctrl.vehicle.interface.rail_phasors`).
    """
    if pattern != "heave":
        raise ValueError(f"pattern {pattern!r}; expected 'heave'")
    if speed is not None and not speed > 0:
        raise ValueError(f"speed {speed!r}; expected a positive speed in m/s or None")
    if side not in ("both", "left", "right"):
        raise ValueError(f"side {side!r}; expected 'both', 'left' or 'right'")
    if side == "left" and model.kind == "2d":
        raise ValueError("side 'left': the 2D model runs on the right (+y) plate only; expected 'both' or 'right'")
    from ..vehicle.interface import rail_phasors

    A, B, C, D = model.linearize(1.0)
    iy = model.index(outputs, "outputs")
    H = ModalResponse(A, B, C[iy], D[iy])
    f = np.asarray(freq_hz, float)
    om = 2 * math.pi * f
    U = rail_phasors(model, om, speed)
    u = sum(U[f"vertical_{s}"] for s in (("left", "right") if side == "both" else (side,)))
    resp = np.array([H(1j * o) @ ui for o, ui in zip(om, u)])
    desc = "unit rail heave" + (f" travelling at {speed:g} m/s" if speed else " (all points in phase)")
    return FrequencyResponse(f, tuple(outputs), resp, desc, tuple(per_rail_unit(o) for o in outputs))


# --------------------------------------------------------------------------- margins
@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of one levitation loop broken at its voltage, the others closed."""

    name: str
    gain_margin_low: float  # smallest loop gain factor (< 1) that keeps the vehicle stable
    gain_margin_high: float  # largest loop gain factor (> 1); inf if none
    gain_margin_low_db: float
    gain_margin_high_db: float
    gain_margin_low_hz: float  # frequency of the imaginary-axis pole at the lower margin
    gain_margin_high_hz: float
    phase_margin_deg: float
    crossover_hz: float
    delay_margin_s: float
    sensitivity_peak: float
    sensitivity_peak_hz: float
    open_loop_unstable_poles: int

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _frequency_grid(eigenvalues: np.ndarray) -> np.ndarray:
    w = np.abs(eigenvalues)
    lo, hi = max(1e-3, 0.1 * w[w > 0].min()), 10 * w.max()
    base = np.logspace(math.log10(lo), math.log10(hi), 6000)
    # densify around each lightly damped pole
    extra = [om * np.linspace(0.95, 1.05, 41) for om in w if 1e-3 < om < hi]
    return np.unique(np.concatenate([base] + extra))


def _siso_margins(L: control.StateSpace, name: str) -> LoopMargins:
    A, B, C, D = (np.asarray(M) for M in (L.A, L.B, L.C, L.D))
    H = ModalResponse(A, B, C, D)
    Lf = lambda om: complex(H(1j * om)[0, 0])  # noqa: E731
    om = _frequency_grid(H.w)
    vals = H.many(om)[:, 0, 0]
    n_unstable = int(np.sum(H.w.real > 0))

    def refine(fun, a, b):
        try:
            return brentq(fun, a, b, xtol=1e-12, rtol=1e-12, maxiter=200)
        except ValueError:
            return 0.5 * (a + b)

    # phase crossovers: Im L = 0 with Re L < 0 -> critical gain -1/L
    crit = []  # (kappa, omega)
    im = vals.imag
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        o = refine(lambda x: Lf(x).imag, om[i], om[i + 1])
        v = Lf(o)
        if v.real < 0:
            crit.append((-1.0 / v.real, o))
    L0 = Lf(0.0).real
    if L0 < 0:
        crit.append((-1.0 / L0, 0.0))
    lows = [(k, o) for k, o in crit if k < 1.0]
    highs = [(k, o) for k, o in crit if k > 1.0]
    gl, gl_om = max(lows) if lows else (0.0, float("nan"))
    gh, gh_om = min(highs) if highs else (math.inf, float("nan"))
    # gain crossovers: |L| = 1
    mag = np.abs(vals) - 1.0
    pms, taus, wcs = [], [], []
    for i in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        o = refine(lambda x: abs(Lf(x)) - 1.0, om[i], om[i + 1])
        ph = math.degrees(np.angle(Lf(o)))
        pm = (ph + 180.0 + 180.0) % 360.0 - 180.0  # 180 + angle, wrapped to (-180, 180]
        pms.append(pm)
        wcs.append(o)
        taus.append(math.radians(pm % 360.0) / o)
    if pms:
        i = int(np.argmin(np.abs(pms)))
        pm, wc = pms[i], wcs[i]
        dm = min(taus)
    else:
        pm, wc, dm = math.inf, float("nan"), math.inf
    Sv = np.abs(1.0 / (1.0 + vals))
    ip = int(np.argmax(Sv))
    S_inf = abs(1.0 / (1.0 + D[0, 0]))  # |S| as omega -> infinity (1 for a strictly proper loop)
    if Sv[ip] < S_inf:  # |S| < 1 everywhere on the grid: the supremum is the high-frequency limit
        Sv = np.append(Sv, S_inf)
        om = np.append(om, math.inf)
        ip = len(Sv) - 1
    db = lambda g: 20 * math.log10(g) if g > 0 else -math.inf  # noqa: E731
    return LoopMargins(
        name=name, gain_margin_low=gl, gain_margin_high=gh, gain_margin_low_db=db(gl),
        gain_margin_high_db=db(gh) if math.isfinite(gh) else math.inf,
        gain_margin_low_hz=gl_om / (2 * math.pi), gain_margin_high_hz=gh_om / (2 * math.pi),
        phase_margin_deg=pm, crossover_hz=wc / (2 * math.pi), delay_margin_s=dm,
        sensitivity_peak=float(Sv[ip]), sensitivity_peak_hz=float(om[ip] / (2 * math.pi)),
        open_loop_unstable_poles=n_unstable)


def loop_margins(model: VehicleModel | None = None, loops: Sequence[str] | None = None) -> list[LoopMargins]:
    """Margins of every (or the named) levitation loop, broken one at a time."""
    model = model or build_vehicle()
    names = list(loops) if loops is not None else model.loop_names()
    return [_siso_margins(open_loop(model, n), n) for n in names]


@dataclass(frozen=True)
class DiskMargin:
    """Multiloop (simultaneous, balanced) disk margin with every loop broken at once."""

    disk_margin: float  # alpha_max
    gain_margin_low: float
    gain_margin_high: float
    phase_margin_deg: float
    worst_freq_hz: float

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_alpha(cls, a: float, worst_freq_hz: float) -> "DiskMargin":
        """The gain and phase ranges of a balanced disk of size ``a`` (see :func:`disk_margin`)."""
        low = (2 - a) / (2 + a) if a < 2 else 0.0
        high = (2 + a) / (2 - a) if a < 2 else math.inf
        return cls(float(a), low, high, math.degrees(2 * math.atan(a / 2)), float(worst_freq_hz))


DISK_GRID_RAD_S = np.logspace(-1.5, 3.7, 50)  # disk_margin's default grid (rad/s) ...
DISK_REFINE_POINTS = 15  # ... refined by this many points between the minimum's neighbours


def disk_margin_refine_grid(om: np.ndarray, i: int) -> np.ndarray:
    """The refinement grid of :func:`disk_margin` around the coarse minimum ``om[i]``."""
    return np.geomspace(om[max(i - 1, 0)], om[min(i + 1, len(om) - 1)], DISK_REFINE_POINTS)


def disk_margin(model: VehicleModel | None = None, freq_hz: np.ndarray | None = None) -> DiskMargin:
    """Balanced (skew 0) multiloop disk margin of all loops broken together.

    Uses ``control.disk_margins`` on the MIMO loop transfer.  For a balanced disk of
    size alpha, each loop may simultaneously take any gain in
    ``[(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)]`` and phase up to
    ``2 atan(alpha/2)`` without losing stability.
    """
    model = model or build_vehicle()
    L = all_loops_open(model)
    if freq_hz is None:
        om = DISK_GRID_RAD_S
    else:
        om = 2 * math.pi * np.asarray(freq_hz, float)
    DM = np.asarray(control.disk_margins(L, om, skew=0.0, returnall=True)[0], float)
    i = int(np.argmin(DM))
    if freq_hz is None:  # refine around the coarse minimum
        om2 = disk_margin_refine_grid(om, i)
        DM2 = np.asarray(control.disk_margins(L, om2, skew=0.0, returnall=True)[0], float)
        if DM2.min() < DM[i]:
            om, DM, i = om2, DM2, int(np.argmin(DM2))
    return DiskMargin.from_alpha(float(DM[i]), float(om[i] / (2 * math.pi)))


@dataclass(frozen=True)
class CommonGainMargin:
    """Range of one common gain factor applied to a set of loops at once (exact, by
    eigenvalues and bisection).  ``gain_margin_high`` is ``inf`` when the vehicle is
    still stable at ``search_limit`` times the nominal gain."""

    loops: tuple[str, ...]
    gain_margin_low: float
    gain_margin_high: float
    search_limit: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["loops"] = list(self.loops)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _abscissa(model: VehicleModel, g: np.ndarray) -> float:
    return float(np.linalg.eigvals(model.linearize(g)[0]).real.max())


def common_gain_margin(model: VehicleModel | None = None, loops: Sequence[str] | None = None,
                       search_limit: float = 1e3, rtol: float = 1e-4) -> CommonGainMargin:
    """Lowest and highest common factor on the named loops (default: all) that keeps the
    vehicle stable, found by bisection on the closed-loop spectral abscissa."""
    model = model or build_vehicle()
    names = list(loops) if loops is not None else model.loop_names()
    idx = [_loop_index(model, n) for n in names]

    def sa(kappa: float) -> float:
        g = np.ones(model.n_loops)
        g[idx] = kappa
        return _abscissa(model, g)

    if sa(1.0) >= 0:
        raise ValueError("the nominal closed loop is unstable: no gain margin")

    def bisect(stable: float, unstable: float) -> float:
        while abs(unstable - stable) > rtol * max(abs(stable), 1e-12):
            mid = math.sqrt(stable * unstable) if stable > 0 and unstable > 0 else 0.5 * (stable + unstable)
            if sa(mid) < 0:
                stable = mid
            else:
                unstable = mid
        return 0.5 * (stable + unstable)

    low = 0.0 if sa(0.0) < 0 else bisect(1.0, 0.0)
    high = math.inf if sa(search_limit) < 0 else bisect(1.0, search_limit)
    return CommonGainMargin(tuple(names), low, high, search_limit)


# --------------------------------------------------------------------------- report
@dataclass(frozen=True)
class StabilityReport:
    model: str
    n_states: int
    stable: bool
    spectral_abscissa: float
    poles: list[Pole]
    loops: list[LoopMargins]
    multiloop_disk_margin: DiskMargin | None
    common_gain: CommonGainMargin | None = None
    version: str = ""
    single_loop: LoopMargins | None = None  # the same loop alone (model 'single_loop'), for comparison

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "n_states": self.n_states,
            "stable": self.stable,
            "spectral_abscissa": self.spectral_abscissa,
            "poles": [p.to_dict() for p in self.poles],
            "loops": [lm.to_dict() for lm in self.loops],
            "multiloop_disk_margin": self.multiloop_disk_margin.to_dict() if self.multiloop_disk_margin else None,
            "common_gain_margin": self.common_gain.to_dict() if self.common_gain else None,
            "single_loop_margins": self.single_loop.to_dict() if self.single_loop else None,
            "version": self.version,
        }

    def mode(self, label: str) -> Pole:
        return find_mode(self.poles, label)

    def pole_table(self, max_freq_hz: float | None = 30.0) -> str:
        rows = [f"{'re [1/s]':>12} {'im [rad/s]':>12} {'f [Hz]':>9} {'damping':>8}  mode"]
        for p in self.poles:
            if p.im < -1e-12 or (max_freq_hz is not None and p.freq_hz > max_freq_hz):
                continue
            rows.append(f"{p.re:12.4f} {p.im:12.4f} {p.freq_hz:9.4f} {p.damping:8.4f}  {p.label}")
        return "\n".join(rows)

    def margin_table(self) -> str:
        """Loop-at-a-time margins beside the single loop's, the multiloop disk margin and the
        common gain margin, with what each means."""
        head = (f"{'loop':<22} {'GM low [dB]':>11} {'GM high [dB]':>12} {'PM [deg]':>9} {'DM [ms]':>8} "
                f"{'fc [Hz]':>8} {'Ms':>6}")
        n = len(self.loops)
        rows = [f"Loop at a time: each loop broken at its voltage while the other {n - 1} stay closed.", head]
        for m in self.loops + ([self.single_loop] if self.single_loop else []):
            name = m.name if m is not self.single_loop else "single loop (alone)"
            rows.append(f"{name:<22} {m.gain_margin_low_db:11.2f} {m.gain_margin_high_db:12.2f} "
                        f"{m.phase_margin_deg:9.2f} {1e3 * m.delay_margin_s:8.3f} {m.crossover_hz:8.3f} "
                        f"{m.sensitivity_peak:6.3f}")
        if n > 1:
            rows.append(f"Reading: with the other {n - 1} loops closed, the magnets on the same bodies back each "
                        f"other up (redundancy), so one loop broken or scaled alone changes little - Ms near 1 "
                        f"and infinite gain margins mean that, not a robust loop. The robustness figures are the "
                        f"single loop alone (last row) and the multiloop disk margin (every loop perturbed at once).")
        if self.multiloop_disk_margin:
            d = self.multiloop_disk_margin
            rows.append(f"multiloop disk margin alpha = {d.disk_margin:.4f}: every loop simultaneously tolerates "
                        f"gain x[{d.gain_margin_low:.3f}, {d.gain_margin_high:.3f}] or +-{d.phase_margin_deg:.1f} deg "
                        f"(worst at {d.worst_freq_hz:.3f} Hz)")
        if self.common_gain:
            c = self.common_gain
            hi = f"{c.gain_margin_high:.4g}" if math.isfinite(c.gain_margin_high) else f"> {c.search_limit:g}"
            rows.append(f"common gain on all {len(c.loops)} loops keeps the vehicle stable for "
                        f"x[{c.gain_margin_low:.4g}, {hi}]")
        return "\n".join(rows)


def stability_report(model: VehicleModel | None = None, margins: bool = True,
                     multiloop: bool = True) -> StabilityReport:
    """Poles, loop margins, multiloop disk margin and common gain margin; with
    ``controller.loop_delay_s > 0`` of the model with its Pade-approximated loop delay
    (:mod:`maglev_ctrl.analysis.delay`)."""
    from .. import __version__
    from .delay import with_loop_delay

    model = with_loop_delay(model or build_vehicle())  # controller.loop_delay_s (Pade), itself when 0
    pl = poles(model)
    sa = max(p.re for p in pl)
    return StabilityReport(
        model=model.kind, n_states=model.n_states, stable=sa < 0, spectral_abscissa=sa, poles=pl,
        loops=loop_margins(model) if margins else [],
        multiloop_disk_margin=disk_margin(model) if multiloop else None,
        common_gain=common_gain_margin(model) if margins and sa < 0 else None,
        version=__version__,
        single_loop=(loop_margins(with_loop_delay(build_vehicle(model.params, "single_loop")))[0]
                     if margins and model.kind != "single_loop" else None))

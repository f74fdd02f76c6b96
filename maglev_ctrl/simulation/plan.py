"""The plan of a run: every check before any long work, and what the run will need.

:func:`check_run` turns a scenario and a parameter set into a :class:`RunPlan` or raises a
:class:`SimulationError` / :class:`~maglev_ctrl.config.params.ParameterError` with one
clear line.  It builds the (cached) vehicle model for its eigenvalues and the guideway
layout, and nothing else: no coupled model, no compiled code, no history arrays.  Its
memory estimate refuses runs whose arrays cannot fit (see :data:`MEMORY_FRACTION`).
"""

from __future__ import annotations

import functools
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..config.params import ParameterError, Params, default_params
from ..config.scenario import VEHICLE_GROUPS, Scenario, default_scenario
from ..guideway.girder import GirderProperties
from ..guideway.layout import Ground, Layout, Span
from ..guideway.modal import FAMILIES, ModalModel
from ..vehicle.model import SIMPLE_KINDS, VehicleModel, build_vehicle
from .history_store import BATCH
from .kernel import DelayLine, delay_capacity
from .timeline import Timeline
from .window import window_floor

__all__ = ["SimulationError", "RunPlan", "check_run", "build_layout", "record_names", "tracked_names",
           "kernel_output_names",
           "rk4_step_limit", "plan_vehicle", "plan_delay",
           "parked_positions", "initial_mode_index",
           "memory_estimate", "history_bytes", "MEMORY_FRACTION", "FAMILIES_2D", "reference_offset"]

MEMORY_FRACTION = 0.5  # a run may use at most this fraction of the physical memory
FAMILIES_2D = ("vertical", "coupled")  # mode families the 2D (left/right symmetric) vehicle excites
BYTES = 8  # one float64 sample


class SimulationError(ValueError):
    """A configuration that cannot run (reported before the run starts)."""


def _rk4_gain(z: np.ndarray) -> np.ndarray:
    return np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


@functools.lru_cache(maxsize=32)
def _step_limit_of(dtype: str, shape: tuple, data: bytes) -> float:
    return _bisect_step_limit(np.frombuffer(data, dtype=dtype).reshape(shape))


def rk4_step_limit(eigenvalues: np.ndarray) -> float:
    """Largest step for which classical RK4 is stable for all given eigenvalues (found once
    per set of eigenvalues in a process: a sweep's runs have the same)."""
    ev = np.asarray(eigenvalues)
    return _step_limit_of(ev.dtype.str, ev.shape, ev.tobytes())


def _bisect_step_limit(eigenvalues: np.ndarray) -> float:
    lam = eigenvalues[np.abs(eigenvalues) > 0]
    lo, hi = 0.0, 10.0 / np.abs(lam).min()
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if np.all(_rk4_gain(lam * mid) <= 1.0 + 1e-12):
            lo = mid
        else:
            hi = mid
    return lo


def build_layout(scenario: Scenario, params: Params) -> Layout | None:
    """The guideway of a scenario: run-in ground, ``n_spans`` simply supported spans (each
    with its ``span_overrides``) or the ``layout.units`` (any span type), run-out ground;
    ``None`` for a rigid track."""
    sc, p = scenario, params
    if sc.rigid_track:
        return None
    if sc.units:
        return _units_layout(sc, p)
    props = []
    for s in range(sc.n_spans):
        ov = dict(sc.span_overrides[s]) if sc.span_overrides else {}
        try:
            pp = p.with_overrides({f"guideway.{k}": v for k, v in ov.items()}) if ov else p
        except ParameterError as exc:
            raise ParameterError(f"{sc.source}: scenario.layout.span_overrides (span {s + 1}): {exc}") from None
        props.append(GirderProperties.from_params(pp))
    els = ([Ground(sc.run_in_m)] if sc.run_in_m > 0 else []) + [Span(pr) for pr in props] + \
        ([Ground(sc.run_out_m)] if sc.run_out_m > 0 else [])
    return Layout(els)


def _units_layout(sc: Scenario, p: Params) -> Layout:
    """Run-in ground, the scenario's ``layout.units`` (any span type), run-out ground."""
    from ..guideway.units import unit_span

    spans = [unit_span(u, p, i, sc.source) for i, u in enumerate(sc.units)]
    return Layout(([Ground(sc.run_in_m)] if sc.run_in_m > 0 else []) + spans +
                  ([Ground(sc.run_out_m)] if sc.run_out_m > 0 else []))


def record_names(model: VehicleModel, channels: Sequence[str]) -> list[str]:
    """The model outputs a run records for ``scenario.output.vehicle_channels`` (groups or
    output names; every sensor gap is always recorded: the validity check needs it)."""
    groups = {
        "gaps": lambda: [f"{s}.gap" for s in model.groups["sensors"]],
        "currents": lambda: [f"{lp}.current" for lp in model.loop_names()],
        "voltages": lambda: [f"{lp}.voltage" for lp in model.loop_names()],
        "forces": lambda: [f"{m}.force_z" for m in model.groups["magnets"]],
        "lateral_forces": lambda: [f"{m}.force_y" for m in model.groups["magnets"]] if model.kind == "3d" else [],
        "cabin": lambda: [n for n in model.output_names if n.startswith("cabin.")],
        "strokes": lambda: [n for n in model.output_names if ".stroke_" in n],
    }
    out: list[str] = []
    for ch in channels:
        if ch in groups:
            out += groups[ch]()
        elif ch in model.output_names:
            out.append(ch)
        else:
            raise ParameterError(f"scenario.output.vehicle_channels: value {ch!r} is neither a group "
                                 f"{VEHICLE_GROUPS} nor an output of the {model.kind} vehicle (e.g. "
                                 f"{model.output_names[0]!r})")
    out += [f"{s}.gap" for s in model.groups["sensors"]]
    seen: set = set()
    return [n for n in out if not (n in seen or seen.add(n))]


@dataclass
class RunPlan:
    """A checked configuration and what follows from it (cheap to make)."""

    sc: Scenario
    p: Params
    model: VehicleModel
    layout: Layout | None
    modes: ModalModel | None  # the girder modes the vehicle kind excites (None: rigid track)
    record: list[str]
    X0: np.ndarray  # vehicle centres at t = 0, m
    x_first_sensor: float  # the position channel's point ahead of the vehicle centre, m (reference_offset)
    track_length: float
    t_end: float
    n_steps: int
    dt_limit: float
    timeline: Timeline
    memory_bytes: int
    tracked: tuple = ()  # outputs the kernel also returns for the magnet summaries (not stored)
    delay: DelayLine | None = None  # the loop delay line (controller.loop_delay_s > 0)
    stream_to: Path | None = None  # the folder the stored histories are written to as the run advances

    @property
    def read_outputs(self) -> tuple:
        """The vehicle outputs the run reads at every step, in the order the
        :class:`~.assemble.Recorder` is handed them: the recorded ones, then the tracked."""
        return tuple(self.record) + tuple(self.tracked)

    @functools.cached_property
    def kernel_outputs(self) -> tuple:
        """The vehicle outputs every compiled coupled step returns (:func:`kernel_output_names`):
        the same for every selection of recorded channels within the default groups, so that
        those runs share one compiled kernel; the run picks :attr:`read_outputs` out of them
        by index (:meth:`~.kernel.CoupledModel.output_rows`)."""
        return kernel_output_names(self.model, self.read_outputs)

    @property
    def n_modes(self) -> int:
        return self.modes.n_modes if self.modes is not None else 0

    @property
    def iface(self):
        """The vehicle's interface (magnets, sensors, their plates and columns)."""
        return self.model.interface

    def modal_parameters(self) -> dict[str, np.ndarray]:
        """Runtime data of the girder modes (empty arrays on a rigid track)."""
        if self.modes is None:
            return ModalModel([], [], ()).runtime_parameters()
        return self.modes.runtime_parameters()


def reference_offset(model: VehicleModel) -> float:
    """Offset (m, ahead of the vehicle centre) of the point the position channel follows:
    the first sensor of the first bogie (the paper's Fig. 11), or for a kind without
    sensors its first load point."""
    iface = model.interface
    pts = iface.sensors or iface.magnets
    return float(pts[0].x)


def _vehicle_length(p: Params, model: VehicleModel) -> tuple[float, str]:
    """The length two vehicles must keep apart, and where it comes from."""
    if model.interface.sensors:
        return float(p["vehicle.length"]), "vehicle.length"
    lo, hi = model.interface.extent
    return hi - lo, "the extent of its load points"


def _unstable_message(p: Params, model: VehicleModel, sa: float) -> str:
    head = f"the {model.kind} vehicle is unstable with these parameters (spectral abscissa {sa:.4g} 1/s"
    if model.loop_names():
        return (f"{head} >= 0 with the loops closed; controller.k1..k5 = "
                f"{[p[f'controller.k{i}'] for i in range(1, 6)]}); expected a stable levitation control - run "
                f"'maglev-ctrl stability' to see the unstable modes")
    return f"{head} > 0; see its parameters vehicle_kinds.*); expected a stable or undamped vehicle"


def _check_vehicle(sc: Scenario, p: Params, model: VehicleModel) -> np.ndarray:
    """The vehicle's eigenvalues (none for a vehicle without states), checked: a controlled
    vehicle must be asymptotically stable, a passive one (no loops) may be undamped."""
    ev = model.eigenvalues  # computed once per vehicle model
    sa = float(ev.real.max()) if ev.size else -math.inf
    marginal = 1e-9 * float(np.abs(ev).max()) if ev.size and not model.loop_names() else 0.0
    if sa >= 0 and (model.loop_names() or sa > marginal):
        raise SimulationError(_unstable_message(p, model, sa))
    length, what = _vehicle_length(p, model)
    if sc.n_vehicles > 1 and sc.vehicle_spacing_m < length:
        raise SimulationError(
            f"{sc.source}: key 'scenario.vehicle_spacing_m': value {sc.vehicle_spacing_m!r} is shorter than "
            f"the vehicle ({what} = {length} m): vehicles would overlap; expected spacing >= {length} m")
    return ev


def _check_step(sc: Scenario, ev: np.ndarray, modes: ModalModel | None) -> float:
    lam = list(ev)
    if modes is not None:
        om, ze = modes.omegas, modes.zetas
        lam += list(-ze * om + 1j * om * np.sqrt(1 - ze ** 2))
    limit = rk4_step_limit(np.array(lam))
    if sc.dt_s > limit:
        raise SimulationError(
            f"{sc.source}: key 'scenario.dt_s': value {sc.dt_s!r} exceeds the stability limit of the RK4 "
            f"scheme for this model ({limit:.4g} s, set by the fastest vehicle or girder mode); "
            f"expected dt_s <= {limit:.4g}")
    return limit


def check_run(scenario: Scenario | None = None, params: Params | None = None,
              layout: Layout | None = None, stream_to: str | Path | None = None) -> RunPlan:
    """Every pre-run check of a simulation, without building the coupled model or compiling
    anything: a stable vehicle, no overlapping vehicles, a valid layout, a stable RK4 step,
    known output channels, a non-empty track and arrays that fit in memory
    (:func:`memory_estimate`).  Returns the :class:`RunPlan`; raises
    :class:`SimulationError` or :class:`~maglev_ctrl.config.params.ParameterError`.
    ``layout`` replaces the scenario's guideway (any mode providers, e.g. FE-built spans).
    ``stream_to``: the run writes its stored histories to this folder as it advances
    (checked here: :func:`~.output.check_output_dir`); memory then holds only the work
    arrays, and the folder's file system must have room for the histories."""
    sc = scenario or default_scenario()
    p = params or default_params()
    model = plan_vehicle(sc, p)
    ev = _check_vehicle(sc, p, model)
    layout = build_layout(sc, p) if layout is None else layout
    modes = None
    if layout is not None and layout.n_spans:
        modes = layout.modal_model(FAMILIES if model.kind == "3d" else FAMILIES_2D)
    dt_limit = _check_step(sc, ev, modes)
    record = record_names(model, sc.vehicle_channels)
    delay = plan_delay(sc, p, model)
    x_first = reference_offset(model)
    X0 = np.array([-x_first - i * sc.vehicle_spacing_m for i in range(sc.n_vehicles)])
    length = layout.total_length if layout else sc.run_in_m + sc.run_out_m
    if length <= 0:
        raise SimulationError(f"{sc.source}: the track is empty (run_in_m + run_out_m = 0 with a rigid "
                              f"track); expected a positive length")
    if sc.speed == 0:  # ---- parked run
        if sc.integrator != "rk4":
            raise SimulationError(f"{sc.source}: key 'scenario.integrator': value {sc.integrator!r}; expected 'rk4' "
                                  f"for a parked run (speed_kmh = 0)")
        X0, t_end = parked_positions(sc, layout), sc.duration_s
        initial_mode_index(sc, modes)  # a clear error for an unknown mode name, before any work
        _check_gap_offset(sc, p, model)
    else:
        t_end = (length + (sc.n_vehicles - 1) * sc.vehicle_spacing_m) / sc.speed + sc.extra_time_s
    n_steps = int(math.ceil(t_end / sc.dt_s - 1e-9))
    plan = RunPlan(sc, p, model, layout, modes, record, X0, x_first, length, t_end, n_steps, dt_limit,
                   Timeline.empty(n_steps, sc.n_vehicles), 0, tracked_names(model, record), delay)
    if stream_to is not None:
        from .output import check_output_dir

        plan.stream_to = check_output_dir(stream_to).path
    plan.memory_bytes = memory_estimate(plan)
    _check_memory(plan)
    _check_disk(plan)
    plan.timeline = Timeline.of(layout, plan.iface, X0, sc.speed, sc.dt_s, n_steps,
                                window_floor(modes) if modes is not None else 1)
    return plan


# ---- magnet model and loop delay
def plan_vehicle(sc: Scenario, p: Params) -> VehicleModel:
    """The vehicle model of a run: ``scenario.model`` with the magnet law
    ``scenario.magnet_model`` (the simple kinds have no magnets: only 'linear')."""
    if sc.model in SIMPLE_KINDS and sc.magnet_model != "linear":
        raise SimulationError(f"{sc.source}: key 'scenario.magnet_model': value {sc.magnet_model!r} with the "
                              f"{sc.model} vehicle, which has no magnets; expected 'linear'")
    return build_vehicle(p, sc.model, sc.magnet_model)


def plan_delay(sc: Scenario, p: Params, model: VehicleModel) -> DelayLine | None:
    """The delay line of a run with ``controller.loop_delay_s > 0`` (None without a delay
    or without control loops); the CVODES path has none."""
    tau = float(p["controller.loop_delay_s"])
    if tau == 0 or not model.n_loops:
        return None
    if sc.integrator != "rk4":
        raise SimulationError(f"{sc.source}: key 'scenario.integrator': value {sc.integrator!r} with "
                              f"controller.loop_delay_s = {tau!r}; expected 'rk4' (only the fixed-step path has the "
                              f"delay line) or a loop delay of 0")
    return DelayLine(tau, sc.dt_s, delay_capacity(tau, sc.dt_s))


def kernel_output_names(model: VehicleModel, read: Sequence[str] = ()) -> tuple[str, ...]:
    """The outputs a compiled coupled step of ``model`` returns for a run that reads the
    outputs ``read``: the outputs of the default recorded groups
    (``Scenario.vehicle_channels``) and every tracked output (:func:`tracked_names`), and
    any of ``read`` outside them (such a run gets a kernel of its own), in the model's
    output order."""
    default = record_names(model, Scenario.vehicle_channels)
    want = set(default) | set(tracked_names(model, ())) | set(read)
    return tuple(n for n in model.output_names if n in want)


def tracked_names(model: VehicleModel, record: Sequence[str]) -> tuple[str, ...]:
    """The outputs the magnet summaries read at every step beyond the recorded ones: with
    the linear magnet each magnet's gap and its loop's current (the validity figure), with
    the nonlinear one every loop's applied voltage and current and every magnet's contact
    force (saturation and contact events); none for a kind without loops."""
    if not model.n_loops:
        return ()
    loops, mags = model.loop_names(), model.groups["magnets"]
    want = [f"{m}.gap" for m in mags] + [f"{lp}.current" for lp in loops]
    if model.magnet != "linear":
        want = [f"{lp}.voltage" for lp in loops] + [f"{lp}.current" for lp in loops] + \
            [f"{m}.contact_force_z" for m in mags if f"{m}.contact_force_z" in model.output_names]
    have = set(record)
    return tuple(n for n in want if n not in have)
# ---- end magnet model and loop delay


# ---- parked runs (scenario.speed_kmh = 0)
def parked_positions(sc: Scenario, layout: Layout | None) -> np.ndarray:
    """Vehicle centres of a parked run: the first at ``park_position_m`` from the start of
    the first span (of the run-in end on a rigid track), the others ``vehicle_spacing_m``
    behind."""
    x0 = float(layout.span_starts[0]) if layout is not None and layout.n_spans else sc.run_in_m
    return np.array([x0 + sc.park_position_m - i * sc.vehicle_spacing_m for i in range(sc.n_vehicles)])


def initial_mode_index(sc: Scenario, modes: ModalModel | None) -> int | None:
    """Flat index of ``scenario.initial_mode`` (``span1.vertical1``), None for ''."""
    if not sc.initial_mode:
        return None
    names = [f"span{m.span + 1}.{m.family}{m.n}" for m in (modes.modes if modes is not None else ())]
    if sc.initial_mode not in names:
        raise SimulationError(f"{sc.source}: key 'scenario.initial_mode': value {sc.initial_mode!r}; expected a "
                              f"girder mode of this layout, e.g. {names[:3]}")
    return names.index(sc.initial_mode)


def _check_gap_offset(sc: Scenario, p: Params, model: VehicleModel) -> None:
    """``scenario.initial_gap_loop`` names a loop of a vehicle of the run and the offset
    keeps the gap open (|offset| < the nominal gap)."""
    from .standstill import split_loop_name

    if not sc.initial_gap_loop:
        return
    i, loop = split_loop_name(sc.initial_gap_loop)
    if i >= sc.n_vehicles or loop not in model.loop_names():
        raise SimulationError(f"{sc.source}: key 'scenario.initial_gap_loop': value {sc.initial_gap_loop!r}; "
                              f"expected a loop of one of the {sc.n_vehicles} {model.kind} vehicle(s), e.g. "
                              f"{model.loop_names()[:2] or 'none: this vehicle kind has no loops'}")
    z_o = p["vehicle.magnet.nominal_gap"]
    if not abs(sc.initial_gap_offset_m) < z_o:
        raise SimulationError(f"{sc.source}: key 'scenario.initial_gap_offset_m': value "
                              f"{sc.initial_gap_offset_m!r}; expected |offset| < the nominal gap {z_o} m")
# ---- end parked runs


def _history_channels(plan: RunPlan) -> int:
    """Channels of the stored histories (an upper bound for the girder: every quantity
    of every recorded point, the quasi-static ones included, and the design-code check
    points: per span between bearings its middle's deflection, acceleration and static
    deflection and four twist points)."""
    sc = plan.sc
    n_spans = plan.layout.n_spans if plan.layout else 0
    per_point = 3 + (4 if plan.model.kind == "3d" else 0) + 2  # girder channels per recorded point
    n_girder = 0
    if plan.modes is not None:
        n_bearing_spans = sum(len(lengths) for lengths in plan.layout.unit_span_lengths)
        n_girder = n_spans * len(sc.girder_points) * per_point + n_bearing_spans * (3 + 4)
    return sc.n_vehicles * (len(plan.record) + 1) + n_girder


def history_bytes(plan: RunPlan) -> int:
    """Bytes of the stored histories (channels x kept samples x 8 bytes): in memory, or on
    disk for a streamed run."""
    sc = plan.sc
    n_keep = (plan.n_steps + sc.record_every - 1) // sc.record_every
    return BYTES * _history_channels(plan) * n_keep


def memory_estimate(plan: RunPlan) -> int:
    """Bytes a run needs: the stored histories (:func:`history_bytes`; a streamed run
    holds only the batches waiting to be written, up to twice :data:`BATCH` steps
    of every channel) plus the work arrays over the whole time line (time axes and the
    quasi-static reference: one array per step for every vertical mode and static channel;
    the CVODES path also keeps every state at every step)."""
    sc, n = plan.sc, plan.n_steps
    n_spans = plan.layout.n_spans if plan.layout else 0
    work_rows = 3 + (plan.n_modes + 2 * n_spans * len(sc.girder_points) if plan.modes is not None else 0)
    if sc.integrator == "cvodes":
        work_rows += plan.model.n_states * sc.n_vehicles + 2 * plan.n_modes + \
            sc.n_vehicles * (plan.model.n_inputs + len(plan.record))
    stored = history_bytes(plan) if plan.stream_to is None else \
        BYTES * _history_channels(plan) * min(n, 2 * BATCH)
    return int(stored + BYTES * work_rows * n)


def _check_disk(plan: RunPlan) -> None:
    """A streamed run's histories must fit on its folder's file system."""
    if plan.stream_to is None:
        return
    need, free = history_bytes(plan), shutil.disk_usage(plan.stream_to).free
    if need > free:
        raise SimulationError(
            f"{plan.stream_to}: the run streams about {need / 2 ** 30:.3g} GiB of histories there, more than the "
            f"{free / 2 ** 30:.3g} GiB free on its file system; expected a folder with room for them, or fewer "
            f"samples: raise 'scenario.output.record_every' (now {plan.sc.record_every}) or record fewer channels")


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _check_memory(plan: RunPlan) -> None:
    total = _physical_memory()
    if total is None or plan.memory_bytes <= MEMORY_FRACTION * total:
        return
    sc = plan.sc
    stream = "" if plan.stream_to is not None else \
        "stream the histories to disk ('Simulation(..., stream_to=folder)', 'simulate --out DIR --stream'), "
    raise SimulationError(
        f"{sc.source}: the run needs about {plan.memory_bytes / 2 ** 30:.3g} GiB ({plan.n_steps} steps of "
        f"{sc.dt_s:g} s over {plan.t_end:.4g} s, {sc.n_vehicles} vehicle(s)), more than "
        f"{MEMORY_FRACTION:.0%} of this machine's {total / 2 ** 30:.3g} GiB; expected a smaller run: "
        f"{stream}raise "
        f"'scenario.output.record_every' (now {sc.record_every}), record fewer channels "
        f"('scenario.output.vehicle_channels', 'scenario.output.girder_points'), a larger 'scenario.dt_s', a higher "
        f"speed, fewer vehicles or a shorter layout")

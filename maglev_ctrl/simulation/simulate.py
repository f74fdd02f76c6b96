"""Coupled vehicle-guideway time simulation (Sec. 4): the toolbox's main job.

``run(scenario, params)`` checks the configuration (:func:`~.plan.check_run`), builds (or
reuses) the compiled coupled model and integrates it on one time line in three phases
(:mod:`.run_loop`):

1. while every magnet and sensor of a vehicle is on rigid ground, the vehicle runs alone
   (it sees only the known irregularity) by the exact RK4 map of its LTI model in modal
   coordinates; the girders are at rest or vibrate freely;
2. from the moment the first point reaches a span until the last one has left, vehicles
   and the girder modes of the units they touch (a window of consecutive units,
   :mod:`.window`) are integrated together by the compiled classical RK4 steps; the other
   units' modes take the same RK4 steps unloaded;
3. between and afterwards the girder modes vibrate freely, in closed form (the exact
   damped free vibration of each mode, not an RK4 approximation).

Phases 1 and 2 give exactly the same RK4 result as integrating everything with the same
step; phase 3 is exact, so it is more accurate than RK4 for the high girder modes.  Entry
onto and exit from a span: the deflected girder's slope jumps from phi'(0) q to 0 at a
support, so a sensor's rail-velocity input is discontinuous when it crosses one.  Every
crossing of a magnet or sensor is therefore made a step boundary (:mod:`.timeline`) and
each step decides "on a span" at its middle, so RK4 keeps its fourth order through entry
and exit and the result does not depend on where a crossing falls within a step.

The parts: :mod:`.plan` (checks, layout, memory estimate), :mod:`.timeline`,
:mod:`.inputs` (irregularity under every point), :mod:`.girder_output`, :mod:`.window`, :mod:`.run_loop`,
:mod:`.assemble` (the result, shared with the CVODES path :mod:`.cvodes`).
"""

from __future__ import annotations

import time as _time
from typing import Callable, Sequence

import numpy as np

from ..analysis.code_checks import filters
from ..config.params import Params
from ..config.scenario import Scenario
from ..guideway.irregularity import IrregularityProfile, load_profile
from ..guideway.layout import Layout
from ..guideway.rail_step import scenario_rail_step, with_rail_step
from ..guideway.taper import TaperedProfile
from .assemble import Recorder, assemble_result
from . import codegen
from .blas import single_blas_thread
from .girder_output import GirderOutputs
from .ground_map import half_modal_map
from .inputs import RailInputs
from .cvodes import run_cvodes
from .kernel import CoupledModel, coupled_model, ground_solver
from .numpy_call import numpy_call
from .plan import RunPlan, SimulationError, build_layout, check_run, initial_mode_index, rk4_step_limit
from .results import SimulationResult
from .run_loop import CHUNK, FixedStepLoop, sigint_deferred
from .window import PHANTOM_CLEARANCE, WINDOW_FLOOR, GirderWindow, uniform_units, window_floor

__all__ = ["run", "Simulation", "rk4_step_limit", "SimulationError", "build_layout", "check_run"]

INTERRUPTED = ("interrupted: the result holds the finished part ('complete = False'; "
               "summary 'simulated_time_s' is the time integrated)")


MIN_KERNEL_SLOTS = 4  # the fewest vehicle slots of a compiled coupled kernel (see kernel_slots)


def kernel_slots(slots: int) -> int:
    """The vehicle slots of the compiled coupled kernel for ``slots`` vehicles at most on
    the window at once: the smallest power of two >= ``slots``, at least
    :data:`MIN_KERNEL_SLOTS`, so that runs of different vehicle counts on the window (1 to
    4, 5 to 8, ...) share one compiled code: a 1-vehicle run and a train with up to 4
    vehicles on a span at once run one library (whatever channels they record within the
    default groups: :attr:`~.plan.RunPlan.kernel_outputs`).  An empty
    slot runs no vehicle code and takes no part in the step's state operations
    (:meth:`~.kernel.CoupledModel.parameter_vector` ``occupied``): about 0.3 us per empty
    slot and step of the base case's compiled chunk, 11.5 us with its vehicle."""
    return max(MIN_KERNEL_SLOTS, 1 << max(int(slots) - 1, 0).bit_length())


class Simulation:
    """A prepared simulation: checked (:func:`~.plan.check_run`), with its inputs ready.
    ``run()`` builds the coupled model (compiled and cached on first use) and integrates.

    ``profile`` replaces the scenario's irregularity (any object with
    ``evaluate(channel, x, order)``); ``layout`` replaces the scenario's guideway (a
    :class:`~maglev_ctrl.guideway.layout.Layout` of any mode providers); ``compiled`` forces
    (True) or avoids (False) the compiled kernel.  The library prints nothing: progress goes
    to the ``on_progress`` callback of :meth:`run` (the command line draws it).
    ``stream_to`` (a folder, checked here) writes the stored histories there as the run
    advances: the result reads them back as memory maps and the folder holds the whole
    result (:meth:`SimulationResult.open <.results.SimulationResult.open>`)."""

    def __init__(self, scenario: Scenario | None = None, params: Params | None = None,
                 profile=None, compiled: bool | None = None,
                 layout: Layout | None = None, stream_to=None):
        with single_blas_thread():
            self._prepare(scenario, params, profile, compiled, layout, stream_to)

    def _prepare(self, scenario, params, profile, compiled, layout, stream_to=None) -> None:
        self.plan: RunPlan = check_run(scenario, params, layout, stream_to)
        self.sc, self.p, self.model = self.plan.sc, self.plan.p, self.plan.model
        self.compiled = compiled
        self.layout, self.modes = self.plan.layout, self.plan.modes
        self.modal_parameters = self.plan.modal_parameters()
        self.record, self.X0, self.n_steps = self.plan.record, self.plan.X0, self.plan.n_steps
        self.dt_limit, self.track_length = self.plan.dt_limit, self.plan.track_length
        self.iface = self.model.interface
        if profile is None:
            sc = self.sc
            profile = load_profile(sc.profile_file) if sc.profile_file else \
                IrregularityProfile.synthesize(self.p, sc.grade, sc.seed, sc.plates)
        rear, front = self.iface.extent
        # every point starts on untouched (zero) profile; the irregularity fades in ahead
        self.profile = TaperedProfile(profile, float(self.X0.max() + front), self.sc.taper_m)
        self.profile = with_rail_step(self.profile, scenario_rail_step(  # [scenario.rail_step]
            self.sc, float(self.X0.max() + front), self.track_length))
        self.inputs = RailInputs(self.profile, self.iface, self.model.n_inputs, self.X0, self.sc.speed)
        self.girder = GirderOutputs(self.layout, self.modes, self.sc.girder_points,
                                    self.p["design_codes.twist_base_length"])

    def crossing_times(self, vehicles: Sequence[int]) -> np.ndarray:
        """Times at which a magnet or sensor of the given vehicles passes a span end."""
        return self.plan.timeline.crossing_times(vehicles)

    def coupled_model(self) -> CoupledModel | None:
        """The coupled model of every girder mode of the layout for this simulation's number
        of vehicle slots (None if no vehicle ever reaches a span).  The fixed-step run
        integrates the same system window by window (:meth:`window_kernels`), with
        :func:`kernel_slots` slots."""
        slots = self.plan.timeline.slots
        if slots == 0:
            return None
        delay = self.plan.delay
        return coupled_model(self.model, slots, self.modes, self.p["guideway.torsion_coupling"],
                             self.plan.kernel_outputs, delay.capacity if delay else 0)

    def window_kernels(self) -> dict[int, tuple[GirderWindow, CoupledModel, object]]:
        """For the first unit of every coupled segment's girder window: the
        :class:`~.window.GirderWindow`, the coupled model of its units and its compiled
        chunk of :data:`~.run_loop.CHUNK` steps, called with NumPy arrays into NumPy arrays
        (:class:`~.numpy_call.NumpyCall`; one model and one compiled code for all windows
        of one structure).  In a window of identical units wider than one
        vehicle's window, each vehicle slot evaluates its own units only.  The kernels have
        :func:`kernel_slots` vehicle slots, the unused ones empty (runtime flags)."""
        tl, out = self.plan.timeline, {}
        for first in sorted({seg.first_unit for seg in tl.segments}):
            # a single simple span is padded with a phantom (window.window_floor)
            win = GirderWindow(self.modes, first, tl.window_units, max(tl.window_units, window_floor(self.modes)),
                               self.plan.X0.min() + self.plan.iface.extent[0] - PHANTOM_CLEARANCE)
            own = tl.vehicle_units if tl.vehicle_units < tl.window_units and uniform_units(win.sub) else None
            cm = coupled_model(self.model, kernel_slots(tl.slots), win.sub, self.p["guideway.torsion_coupling"],
                               self.plan.kernel_outputs, self.plan.delay.capacity if self.plan.delay else 0,
                               vehicle_units=own, single_unit=own is None and win.width == WINDOW_FLOOR
                               and window_floor(self.modes) == WINDOW_FLOOR)
            cm.request_chunk(CHUNK, self.compiled)  # compiles while the next window's model is built
            out[first] = (win, cm)
        return {first: (win, cm, numpy_call(cm.chunk(CHUNK, self.compiled))) for first, (win, cm) in out.items()}

    def run(self, on_progress: Callable[[float], None] | None = None) -> SimulationResult:
        """Integrate; ``on_progress(fraction)`` is called as the run advances (raising
        ``KeyboardInterrupt`` from it stops the run like SIGINT)."""
        if self.sc.integrator == "cvodes":
            return run_cvodes(self, on_progress, INTERRUPTED)
        with single_blas_thread():
            return self._run_fixed_step(on_progress)

    def _run_fixed_step(self, on_progress: Callable[[float], None] | None) -> SimulationResult:
        plan, h = self.plan, self.sc.dt_s
        t0 = _time.perf_counter()
        with sigint_deferred() as flag:  # SIGINT stops the run between compiled calls
            kernels, ground = self._compiled_parts(h)
            t_build = _time.perf_counter() - t0
            rec = Recorder(plan, self.girder.maps())
            loop = FixedStepLoop(plan, self.inputs, rec, kernels, ground, self._reporter(on_progress), plan.delay)
            if self.sc.speed == 0:  # a parked run starts at rest on the sagging girder
                loop.start_parked(initial_mode_index(self.sc, self.modes), self.sc.initial_mode_velocity)
            complete = loop.run(flag)
            n_done = plan.n_steps if complete else loop.n_done
            messages = [] if complete else [INTERRUPTED]
            rec.finish()  # the recording's last batches
            t_run = _time.perf_counter() - t0 - t_build
            # a later SIGINT only sets the flag: the result of the finished part is assembled
            return assemble_result(plan, rec, self.girder, n_done, complete, messages,
                                   {"build_s": t_build, "run_s": t_run})

    def _compiled_parts(self, h: float) -> tuple[dict, object]:
        """The :meth:`window_kernels` and the ground phase, their libraries compiled side by
        side: once the coupled kernel (the longest compile) is being compiled, the ground
        phase and the irregularity evaluators request theirs (:func:`.codegen.meanwhile`),
        and the design checks' filters are imported while the compilers run (with every
        library cached, when the checks first use them); then it waits for all (so that a
        result's ``build_s`` holds every compile)."""
        plan, ground = self.plan, []

        def start_others() -> None:
            ground.append(half_modal_map(ground_solver(self.model, h, plan.read_outputs, plan.delay, self.compiled,
                                                       plan.kernel_outputs),
                                         self.inputs.rail_columns))
            self.inputs.prepare()

        # a run with a girder checks it (the checks' filters: an import of most of a second)
        with codegen.meanwhile(start_others, idle=(filters,) if self.layout else ()):
            kernels = self.window_kernels()
        ground[0].wait_built()
        self.inputs.prepare(wait=True)
        return kernels, ground[0]

    def _reporter(self, on_progress: Callable[[float], None] | None) -> Callable[[int], None]:
        """Turns work done (vehicle- and girder-steps) into a fraction for ``on_progress``."""
        N, Nv = self.n_steps, self.sc.n_vehicles
        total, work = N * (Nv + 1), [0]

        def report(k: int) -> None:
            work[0] += k
            frac = min(1.0, work[0] / total)
            if on_progress:
                on_progress(frac)

        return report


def run(scenario: Scenario | None = None, params: Params | None = None, **kw) -> SimulationResult:
    """Check, build and run a scenario (default: the paper's base case)."""
    return Simulation(scenario, params, **kw).run()

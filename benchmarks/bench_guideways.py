"""Cost of a real guideway in the coupled time simulation, as a ratio against the simple
span measured in the same run on the same machine.

    python benchmarks/bench_guideways.py [--repeat N]

Both cases are the paper's base case (3D vehicle, 300 km/h, one vehicle, normal
irregularity, dt = 0.5 ms, 200 m run-in and 75 m run-out of rigid ground) with its one span
replaced:

1. the analytic simple span, 25 m, 30 modes (10 vertical, 10 lateral, 10 torsion);
2. a three-span continuous girder 25 + 25 + 25 m (beam FE provider, 40 elements per span),
   60 modes (20 per family), layout.units = [{type = "continuous", ...}].

The figure is the median wall time of ``Simulation.run()`` after the compiled code is built
(``timing['run_s']``: the integration, without building/compiling), and beside it the
median process CPU time of the whole ``run()`` (result assembly included), which a loaded
machine distorts less.  The CPU time of ``Simulation(...)`` itself (the run plan and the
layout: the FE unit is solved by the first and reused by the others) is printed apart.
The timed runs of the two cases alternate, so a change of the machine's load hits both
alike.  The continuous unit's layout is 50 m longer, so its
coupled phase lasts 50 m / V longer: the per-step cost of the coupled phase is printed
too, and the split of each run's CPU time into its compiled coupled steps (the compiled
chunk timed alone in CPU time, called as the run loop calls it (through its buffer), per step, times the steps
it runs, padding included) and the rest (ground steps, inputs, recording, assembly), from
which follows the coupled step the continuous unit may cost for the CPU ratio to stay
below 2.  Target (issue 13): the run ratio < 2.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from maglev_ctrl.config.load import load_config
from maglev_ctrl.simulation.numpy_call import numpy_call
from maglev_ctrl.simulation.run_loop import CHUNK
from maglev_ctrl.simulation.simulate import Simulation

CONTINUOUS = {"type": "continuous", "spans": [25.0, 25.0, 25.0], "elements_per_span": 40,
              "n_modes": {"vertical": 20, "lateral": 20, "torsion": 20}}


class Case:
    """One benchmark case: its built simulation, timed runs and the compiled step alone."""

    def __init__(self, name: str, overrides: dict):
        self.name = name
        self.cfg = load_config(None, overrides=overrides)
        res = self._sim().run()  # builds (or loads) the compiled code
        self.build_s = res.timing["build_s"]
        self.runs: list[float] = []
        self.cpu: list[float] = []
        self.setup: list[float] = []  # CPU of Simulation(...) (the layout built: an FE unit solved or reused)
        self.steps = sum(seg.n1 - seg.n0 for seg in self.sim.plan.timeline.segments)
        self.calls = sum(-(-len(self.sim.plan.timeline.substeps(s.n0, s.n1, s.active)[0]) // CHUNK)
                         for s in self.sim.plan.timeline.segments)

    def _sim(self) -> Simulation:
        self.sim = Simulation(self.cfg.scenario, self.cfg.params)
        return self.sim

    def run(self) -> None:
        c0 = time.process_time()
        sim = self._sim()
        self.setup.append(time.process_time() - c0)
        c0 = time.process_time()
        self.runs.append(sim.run().timing["run_s"])
        self.cpu.append(time.process_time() - c0)

    def chunk_step_s(self, repeat: int) -> float:
        """Median CPU time per step of one compiled chunk call (CHUNK steps) on the span,
        through :func:`~maglev_ctrl.simulation.numpy_call.numpy_call` as the run loop calls it
        (the coupled model of the layout with one vehicle slot: the run's kernel has four, three
        of them empty, 0.3 us per step each)."""
        cm = self.sim.coupled_model()
        chunk = numpy_call(cm.chunk(CHUNK))
        sc = self.cfg.scenario
        x0 = float(self.sim.plan.X0[0])
        P = cm.parameter_vector(sc.speed, [x0] + [-1e7] * (cm.n_vehicles - 1), self.sim.modal_parameters)
        t_on = (self.sim.plan.layout.span_starts[0] + 10.0 - x0) / sc.speed  # on the span
        nu = cm.nu * cm.n_vehicles
        U = np.zeros((nu, CHUNK))
        args = (np.zeros(cm.n_state), t_on + sc.dt_s * np.arange(CHUNK)[None, :], np.full((1, CHUNK), sc.dt_s),
                U, U, U, P)
        times = []
        chunk(*args)
        for _ in range(repeat):
            t0 = time.process_time()
            for _ in range(4):
                chunk(*args)
            times.append((time.process_time() - t0) / 4)
        return statistics.median(times) / CHUNK

    @property
    def run_s(self) -> float:
        return statistics.median(self.runs)

    @property
    def cpu_s(self) -> float:
        return statistics.median(self.cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per case after the first (default 3)")
    args = ap.parse_args()
    cases = [Case("simple span, analytic", {}), Case("3-span continuous, FE", {"scenario.layout.units": [CONTINUOUS]})]
    for _ in range(args.repeat):
        for c in cases:
            c.run()
    simple, cont = cases
    step = {c.name: c.chunk_step_s(5 * args.repeat) for c in cases}
    for c in cases:
        coupled = step[c.name] * c.calls * CHUNK
        print(f"{c.name:<24} {c.sim.modes.n_modes:3d} modes  run {c.run_s:7.3f} s wall, {c.cpu_s:.3f} s CPU "
              f"(median of {args.repeat})  first build {c.build_s:6.1f} s  coupled steps {c.steps} ({c.calls} "
              f"chunks of {CHUNK})  compiled step {1e3 * step[c.name]:.4f} ms CPU: coupled {coupled:.3f} s + "
              f"rest {c.cpu_s - coupled:.3f} s of CPU; set-up before run() {1e3 * statistics.median(c.setup):.1f} ms "
              f"CPU")
    print(f"run ratio continuous(60 modes) / simple(30 modes) = {cont.run_s / simple.run_s:.2f} (target < 2)")
    print(f"  in process CPU time of the whole run() (assembling the result included; less sensitive to a "
          f"loaded machine): {cont.cpu_s / simple.cpu_s:.2f} ({cont.cpu_s:.3f} s against {simple.cpu_s:.3f} s)")
    # the 75 m unit is coupled 2.4 times as many steps as the 25 m span; the ground steps
    # (cheap, exact RK4 map) are counted in both run times, so this ratio is an upper bound
    print(f"per coupled step: {cont.run_s / cont.steps / (simple.run_s / simple.steps):.2f} "
          f"({1e3 * cont.run_s / cont.steps:.2f} ms against {1e3 * simple.run_s / simple.steps:.2f} ms)")
    # cpu_c = rest_c + n_c t_c < 2 cpu_s  <=>  t_c < (2 cpu_s - rest_c) / n_c
    n_c = cont.calls * CHUNK
    allowed = (2 * simple.cpu_s - (cont.cpu_s - step[cont.name] * n_c)) / n_c
    print(f"compiled step ratio: {step[cont.name] / step[simple.name]:.2f}; a CPU ratio < 2 allows the continuous "
          f"unit's compiled step up to {1e3 * allowed:.4f} ms ({allowed / step[simple.name]:.2f} x the simple "
          f"span's; negative: the rest alone exceeds twice the simple span's run)")


if __name__ == "__main__":
    main()

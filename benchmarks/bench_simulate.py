"""Speed of the coupled time simulation, as ratios against baselines measured in the same
run on the same machine.

    python benchmarks/bench_simulate.py [--quick]

Cases (3D vehicle, Table 1-5 parameters):

1. the paper's base case (300 km/h, one vehicle, 300 m of track with one 25 m span,
   7200 steps of 0.5 ms): compiled fast path, first run (includes building and compiling
   when the code is not in the cache) and cached runs;
2. the same steps through CasADi's virtual machine (no compiled code): ratio VM / compiled;
3. the base case by the CVODES reference path (spline inputs, restarts at the support
   crossings, rtol 1e-6): the first run in the process (which builds the symbolic
   Jacobian) and a second one, against the compiled fast path: ratio CVODES / fast;
4. ten vehicles (d_v = 12.1 m) at 230 km/h over one 25 m span: wall time against the
   simulated time (real-time factor, target > 1) and peak memory of the result;
5. the base case with the nonlinear magnet (scenario.magnet_model, target <= 2x the linear
   one) and with a 0.2 ms loop delay on every loop (the delay line), each against the
   linear undelayed base case measured in the same function (:func:`magnet_and_delay`).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import os
import sys
import tempfile
import time

from maglev_ctrl.config.params import default_params
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.simulate import Simulation


def timed(sim_factory, repeat: int) -> tuple[float, object]:
    times, res = [], None
    for _ in range(repeat):
        sim = sim_factory()
        t0 = time.perf_counter()
        res = sim.run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no CVODES case")
    a = ap.parse_args()
    rep = 1 if a.quick else 3
    base = load_scenario()
    print(f"{'case':<52} {'wall s':>9} {'ratio':>9}")

    with tempfile.TemporaryDirectory() as empty:  # an empty code cache: build and compile from scratch
        old = os.environ.get("MAGLEV_CTRL_CACHE")
        os.environ["MAGLEV_CTRL_CACHE"] = empty
        t0 = time.perf_counter()
        first = Simulation(base).run()
        t_first = time.perf_counter() - t0
        if old is None:
            del os.environ["MAGLEV_CTRL_CACHE"]
        else:
            os.environ["MAGLEV_CTRL_CACHE"] = old
    t_fast, res = timed(lambda: Simulation(base), rep)
    print(f"{'base case, first run (build + compile, empty cache)':<52} {t_first:9.3f}")
    print(f"{'base case, compiled, cached (median)':<52} {t_fast:9.3f} {1.0:9.2f}")
    print(f"{'  simulated time / wall time':<52} {'':9} {res.summary['simulated_time_s'] / t_fast:9.1f}")
    t_vm, _ = timed(lambda: Simulation(base, compiled=False), 1)
    print(f"{'base case, CasADi virtual machine':<52} {t_vm:9.3f} {t_vm / t_fast:9.2f}")

    if not a.quick:
        cv = base.replace(integrator="cvodes", cvodes_rtol=1e-6)
        t_cv1, _ = timed(lambda: Simulation(cv), 1)
        t_cv, _ = timed(lambda: Simulation(cv), 1)
        print(f"{'base case, CVODES reference (rtol 1e-6), first run':<52} {t_cv1:9.3f} {t_cv1 / t_fast:9.2f}")
        print(f"{'base case, CVODES reference (rtol 1e-6), second run':<52} {t_cv:9.3f} {t_cv / t_fast:9.2f}")

    train = load_scenario(overrides={"scenario.n_vehicles": 10, "scenario.speed_kmh": 230.0,
                                     "scenario.layout.run_in_m": 50.0, "scenario.layout.run_out_m": 25.0,
                                     "scenario.output.vehicle_channels": ["cabin"]})
    Simulation(train).run()  # build and compile once
    t_tr, r = timed(lambda: Simulation(train), rep)
    T = r.summary["simulated_time_s"]
    print(f"{'10 vehicles, 230 km/h, one 25 m span (cached)':<52} {t_tr:9.3f}")
    print(f"{'  simulated time / wall time (target > 1)':<52} {'':9} {T / t_tr:9.2f}")
    nbytes = sum(v.nbytes for v in r.channels.values())
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{'  result size MB / peak RSS MB of this process':<52} {nbytes / 2**20:9.1f} {rss:9.0f}")
    del first
    magnet_and_delay(rep)
    return 0


def magnet_and_delay(rep: int) -> None:
    """Case 5: nonlinear magnet and loop delay line against the linear base case (cached runs)."""
    base = load_scenario()
    nonlinear = load_scenario(overrides={"scenario.magnet_model": "nonlinear"})
    delayed = default_params().with_overrides({"controller.loop_delay_s": 0.2e-3})
    for sc, p in ((base, None), (nonlinear, None), (base, delayed), (nonlinear, delayed)):
        Simulation(sc, p).run()  # build and compile once
    t_lin, _ = timed(lambda: Simulation(base), rep)
    t_nl, _ = timed(lambda: Simulation(nonlinear), rep)
    t_del, _ = timed(lambda: Simulation(base, delayed), rep)
    t_nld, _ = timed(lambda: Simulation(nonlinear, delayed), rep)
    print(f"{'base case, linear magnet (cached)':<52} {t_lin:9.3f} {1.0:9.2f}")
    print(f"{'base case, nonlinear magnet (target <= 2x)':<52} {t_nl:9.3f} {t_nl / t_lin:9.2f}")
    print(f"{'base case, linear, 0.2 ms delay line on all loops':<52} {t_del:9.3f} {t_del / t_lin:9.2f}")
    print(f"{'  nonlinear + delay line / nonlinear (its own cost)':<52} {t_nld:9.3f} {t_nld / t_nl:9.2f}")


if __name__ == "__main__":
    sys.exit(main())

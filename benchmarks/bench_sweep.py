"""Wall time of the Sec. 5.3 speed sweep: 10 vehicles (3D, d_v = 12.1 m) over one 25 m
girder at 49 speeds from 20 to 500 km/h, with N worker processes against the same runs
one after another in one process (both measured here, in this run).

    python benchmarks/bench_sweep.py [--workers 2] [--speeds 20:500:10] [--model 3d] [--abba] [--rounds N]

Prints the two wall times and their ratio (the parallel speed-up, target >= 1.9x on 2
workers), and where the parallel efficiency goes, from the runs' own wall times in the
tables: the slowdown of each run when the workers run side by side (the sum of the runs'
times, parallel against one process: cores, caches and memory shared) and the rest
(start-up of the worker processes and the tail where a worker has nothing left to do).
``--abba`` times the sweeps as parallel, one process, one process, parallel and compares
the means (on a machine whose speed drifts by several per cent over minutes, the plain
order's ratio scattered from 1.77x to 2.06x in five runs).  ``--rounds N`` repeats the
whole measurement N times and holds the median round's speed-up against the target (one
ABBA measurement scattered from 1.81x to 2.03x within an hour); every round's is printed.
Before the timed legs one untimed sweep in one process warms this process up (``--cold``
leaves it out): a process's first sweep is 4-8 % slower than its next ones, of either
kind (three sweeps in one process: 39.2, 37.4 and 37.7 s, with 154, 32 and 35 thousand
page faults; the allocator is still growing), and that first leg went to whichever kind
comes first (the parallel one in ABBA).  The forked workers start from this process, so
they start warm too.  ``--json FILE`` writes the figures for the README's table
(``bench_simulate.py --readme``)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from maglev_ctrl.simulation import sweep
from maglev_ctrl.config.params import models_dir


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--speeds", default="20:500:10")
    ap.add_argument("--model", default="3d")
    ap.add_argument("--keep", metavar="DIR", help="keep the parallel sweep's table in DIR")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    ap.add_argument("--abba", action="store_true",
                    help="time the sweeps in the order parallel, one process, one process, parallel and compare "
                         "the sums (a drift of the machine's speed over the measurement cancels to first order)")
    ap.add_argument("--cold", action="store_true", help="no untimed warm-up sweep before the timed legs")
    ap.add_argument("--rounds", type=int, default=1,
                    help="repeat the measurement; the speed-up is the median of the rounds' (each listed)")
    a = ap.parse_args()
    spec = sweep.SweepSpec(tuple(sweep.parse_range(a.speeds)), str(models_dir() / "train_sec53.toml"),
                           base_overrides=(f'scenario.model="{a.model}"',),
                           channels=("span1.mid.deflection", "span1.mid.acceleration", "span1.quarter.deflection",
                                     "span1.quarter.acceleration", "vehicle1.cabin.acc_z", "vehicle10.cabin.acc_z"))
    # compile once beforehand so that neither timing includes the C compiler
    sweep.run_one(spec, spec.runs()[-1])
    times: dict[int, list[float]] = {a.workers: [], 1: []}
    tables: dict[int, list[list[dict]]] = {a.workers: [], 1: []}
    legs = (a.workers, 1, 1, a.workers) if a.abba else (a.workers, 1)
    with tempfile.TemporaryDirectory() as tmp:
        if not a.cold:
            t0 = time.perf_counter()
            sweep.run_sweep(spec, Path(tmp) / "warm-up", workers=1)
            print(f"untimed warm-up sweep in one process: {time.perf_counter() - t0:.1f} s", flush=True)
        for k, workers in enumerate(legs * max(1, a.rounds)):
            out = Path(a.keep) if a.keep and k == 0 else Path(tmp) / f"sweep{k}"
            t0 = time.perf_counter()
            tables[workers].append(sweep.run_sweep(spec, out, workers=workers))
            times[workers].append(time.perf_counter() - t0)
    per = len(legs) // 2  # legs of each kind per round
    rounds = [(sum(times[a.workers][r * per:(r + 1) * per]) / per, sum(times[1][r * per:(r + 1) * per]) / per)
              for r in range(len(times[1]) // per)]
    speedups = [ts / tp for tp, ts in rounds]
    t_par, t_ser = rounds[speedups.index(statistics.median_low(speedups))]  # the median round (the lower middle one)
    rows_p, rows_s = tables[a.workers][0], tables[1][0]
    # every run keeps BLAS on one thread (simulation.blas) in the workers and in one process
    # alike; compare numbers with a relative tolerance all the same (summation order)
    worst = 0.0
    for rp, rs in zip(rows_p, rows_s):
        for k, v in rp.items():
            if k in ("wall_s", "run_id", "status", "reason"):
                if k in ("status", "reason") and v != rs[k]:
                    worst = float("inf")
                continue
            try:
                x, y = float(v), float(rs[k])
            except (TypeError, ValueError):  # text columns (check verdicts, names, sources)
                worst = worst if v == rs[k] else float("inf")
                continue
            if x != y and not (x != x and y != y):  # NaN in both tables agrees
                worst = max(worst, abs(x - y) / max(abs(x), abs(y)))
    n = len(spec.runs())
    load = os.getloadavg()[0]
    sum_p, sum_s = (sum(float(r["wall_s"]) for t in tables[w] for r in t) / len(tables[w]) for w in (a.workers, 1))
    ideal = sum_p / a.workers
    tail = sum(times[a.workers]) / len(times[a.workers]) - ideal  # over every round, as the sums
    if a.abba:
        for r in range(len(rounds)):
            order = (times[a.workers][2 * r], *times[1][2 * r:2 * r + 2], times[a.workers][2 * r + 1])
            print(f"order parallel, one process, one process, parallel: {', '.join(f'{t:.1f} s' for t in order)} "
                  f"({speedups[r]:.2f}x)")
    if len(rounds) > 1:
        print(f"{len(rounds)} rounds: {', '.join(f'{x:.2f}x' for x in speedups)}; the median round follows")
    print(f"{n} runs ({a.model}, 10 vehicles): {a.workers} workers {t_par:.1f} s, one process {t_ser:.1f} s, "
          f"speed-up {t_ser / t_par:.2f}x (target >= 1.9x); largest relative difference between the tables "
          f"{worst:.2e}; load average {load:.2f} at the end")
    print(f"  runs side by side are {sum_p / sum_s:.2f}x slower each (sum of run times {sum_p:.1f} s against "
          f"{sum_s:.1f} s); start-up and tail {tail:.1f} s of the parallel legs' mean "
          f"(perfect sharing of the parallel runs' work: {ideal:.1f} s)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"runs": n, "workers": a.workers, "parallel_s": t_par, "serial_s": t_ser,
                       "speedup": t_ser / t_par, "side_by_side_slowdown": sum_p / sum_s,
                       "startup_and_tail_s": tail, "load_average_end": load, "abba": a.abba, "cold": a.cold,
                       "times_parallel_s": times[a.workers], "times_serial_s": times[1],
                       "round_speedups": speedups}, fh, indent=1)
    return 0 if worst < 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())

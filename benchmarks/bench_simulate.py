"""Speed of the coupled time simulation against the targets of the speed issue, every
ratio against a baseline measured in the same run on the same machine.

    python benchmarks/bench_simulate.py [--quick] [--repeat N] [--first-repeat N] [--json FILE]

Cases (3D vehicle, the parameter files' values):

* base case (300 km/h, one vehicle, 300 m of track with one 25 m span, 30 girder modes,
  7200 steps of 0.5 ms), smooth track and normal irregularity: the whole
  ``Simulation(scenario).run()`` (set-up included, compiled code cached) against the
  solve_ivp RK45 baseline of ``baseline_numpy.py`` (target >= 100x), with the baseline's
  agreement check (peak midspan deflection and gap deviation within 1 %).  The baseline's
  time moves between runs on this machine (1.24-1.88 s for the smooth track in six runs
  of one hour, alone and with one BLAS thread alike), so it is timed in
  ``--baseline-rounds`` rounds (3), each after ``--repeat`` runs of the toolbox: the
  medians of both against each other, the baseline's fastest and slowest in the row;
* its time split (set-up, irregularity inputs, ground phase, compiled kernel, girder free
  vibration, recording, result assembly) from a profile of the normal case, and the
  smooth track's ceiling: the baseline's CPU time over the profiled CPU time of the
  compiled kernel alone (the ratio the run would reach if every other part cost nothing);
* ten vehicles (d_v = 12.1 m, 230 km/h, one 25 m span, ``train_sec53.toml``) against real
  time (target >= 3x);
* the first run in a fresh process with an empty code cache (target <= 10 s for any
  layout: the base case, the Sec. 5.3 train on one span and on 10 spans, one vehicle over
  10 spans, a 3-span continuous FE girder, a mixed layout of simple spans and that
  girder; ``--first-repeat`` runs of each, 3 by default, the median against the target),
  the number of coupled-step libraries one cache holds after the base case, a k4
  sweep, the train and the 10-span layout, and the build of the coupled model in a fresh
  process with the code in the cache (target <= 1 s);
* one vehicle over 10 spans at 40 km/h: wall time against simulated time (target
  <= 0.25), cached code;
* peak RSS of a fresh process running 10 vehicles over 10 spans, histories in memory and
  streamed to disk (target <= 1 GB);
* the base case with the nonlinear magnet (``scenario.magnet_model``, target <= 2x the
  linear one) and with a 0.2 ms loop delay on every loop (the delay line), each against
  the linear undelayed base case measured with it (:func:`magnet_and_delay`);
* with ``--cvodes``: the base case by the CVODES reference path (rtol 1e-6), its first
  run in the process (which builds the symbolic Jacobian) and a second one, against the
  compiled fast path.

``--quick`` runs each timed case once and leaves out the baseline with irregularity, the
10-span cases and the empty-cache run.  The sweep target is in ``bench_sweep.py``.
``--readme README.md [--sweep-json FILE]`` rewrites the README's Performance table from
this run (and a ``bench_sweep.py --json`` file); with ``--from-json FILE`` from the rows
an earlier ``--json FILE`` run wrote, without measuring.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from baseline_numpy import compare  # noqa: E402

from maglev_ctrl.config.params import models_dir  # noqa: E402
from maglev_ctrl.config.scenario import load_scenario  # noqa: E402
from maglev_ctrl.simulation.simulate import Simulation  # noqa: E402

ROWS: list[dict] = []


def row(case: str, value: float, unit: str, target: str = "", ratio: float | None = None, ok: bool | None = None,
        cpu: float | None = None, cpu_ratio: float | None = None, cpu_ok: bool | None = None):
    """One line of the table: the wall-time value, ratio and verdict, and the same from the
    CPU time of this process where it is measured (on a machine shared with other work
    the CPU time of a single-threaded run is the better estimate of its quiet wall time)."""
    ROWS.append({"case": case, "value": value, "unit": unit, "target": target, "ratio": ratio, "ok": ok,
                 "cpu": cpu, "cpu_ratio": cpu_ratio, "cpu_ok": cpu_ok})
    f = lambda v, w: "" if v is None else f"{v:{w}.3f}"  # noqa: E731
    verdict = lambda v: "" if v is None else ("meets" if v else "MISSES")  # noqa: E731
    print(f"{case:<66} {value:9.3f} {unit:<3} {f(cpu, 9):>9} {f(ratio, 9):>9} {f(cpu_ratio, 9):>9}  {target:<16} "
          f"{verdict(ok)} {verdict(cpu_ok)}", flush=True)


def timed_runs(sc, repeat: int, warm_up: bool = True) -> tuple[list[float], list[float], object]:
    """Wall and CPU times of ``repeat`` runs of ``Simulation(sc).run()`` (set-up included),
    after one warm-up run (code compiled or loaded, profile grids built) unless ``warm_up``
    is False, and the last result."""
    if warm_up:
        Simulation(sc).run()
    walls, cpus, res = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = Simulation(sc).run()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return walls, cpus, res


def whole_run(sc, repeat: int, warm_up: bool = True) -> tuple[float, float, object]:
    """Median wall and CPU time of :func:`timed_runs` and the last result."""
    walls, cpus, res = timed_runs(sc, repeat, warm_up)
    return statistics.median(walls), statistics.median(cpus), res


def against_baseline(sc, repeat: int, rounds: int) -> tuple[float, float, dict]:
    """The toolbox's and the baseline's times on ``sc`` in ``rounds`` rounds, each
    ``repeat`` toolbox runs then one baseline run (a drift of the machine's speed falls on
    both alike): the toolbox's median wall and CPU time over all its runs, and the
    baseline's comparison (:func:`baseline_numpy.compare`) of the last round with its
    median wall and CPU time over the rounds and the fastest and slowest wall times."""
    walls, cpus, bw, bc, c = [], [], [], [], {}
    for r in range(rounds):
        w, cp, _ = timed_runs(sc, repeat, warm_up=r == 0)
        walls += w
        cpus += cp
        c = compare(sc)
        bw.append(c["wall_s"])
        bc.append(c["cpu_s"])
    c.update(wall_s=statistics.median(bw), cpu_s=statistics.median(bc), wall_min_s=min(bw), wall_max_s=max(bw),
             rounds=rounds)
    return statistics.median(walls), statistics.median(cpus), c


def child(code: str, env: dict | None = None, args: list[str] | None = None) -> dict:
    """Run Python ``code`` in a fresh process; it prints one JSON line, which is returned
    with the child's peak RSS (MB): VmHWM of its own address space where /proc has it
    (Linux keeps ``ru_maxrss`` across exec, so there it would also hold this benchmark's
    own resident size at the fork), else ``ru_maxrss``."""
    wrapped = code + "\nimport resource, json as _j\n_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n" \
                     "try:\n    _kb = int(next(l for l in open('/proc/self/status') if l.startswith('VmHWM:')).split()[1])\n" \
                     "except (OSError, StopIteration):\n    pass\n" \
                     "print(_j.dumps({**OUT, 'rss_mb': _kb / 1024}))\n"
    out = subprocess.run([sys.executable, "-c", wrapped, *(args or [])], capture_output=True, text=True,
                         env={**os.environ, **(env or {})}, check=False)
    if out.returncode:
        raise RuntimeError(f"child failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


SPLIT = {  # profile entries (file, function) -> part of the run
    ("simulate.py", "__init__"): "set-up (checks, layout, profile, inputs object)",
    ("inputs.py", "__call__"): "irregularity inputs",
    ("ground_map.py", "run"): "ground phase (RK4 map on rigid ground)",
    ("kernel.py", "run"): "ground phase (RK4 map on rigid ground)",
    ("~", "<method 'call' of 'casadi._casadi.Function' objects>"): "compiled kernel",
    ("~", "<built-in method casadi._casadi.Function_call>"): "compiled kernel",
    ("numpy_call.py", "__call__"): "compiled kernel",
    ("run_loop.py", "girder_free"): "girder free vibration (closed form)",
    ("assemble.py", "store_vehicle"): "recording (extremes, stored samples)",
    ("assemble.py", "store_girder"): "recording (extremes, stored samples)",
    ("assemble.py", "finish"): "recording (extremes, stored samples)",
    ("assemble.py", "assemble_result"): "result assembly (quasi-static reference, summaries, checks)",
}


def time_split(sc, n: int = 5) -> dict[str, float]:
    """CPU milliseconds per run of each part (cumulative profile times, measured with the
    process's CPU clock so that other work on the machine does not enter; the profiler's
    own overhead is in them)."""
    Simulation(sc).run()
    pr = cProfile.Profile(time.process_time)
    for _ in range(n):
        pr.enable()
        Simulation(sc).run()
        pr.disable()
    parts: dict[str, float] = {}
    for (f, _, fn), (_, _, _, ct, _) in pstats.Stats(pr).stats.items():
        for (fe, name), part in SPLIT.items():
            if fn == name and (fe == "~" or f.endswith(fe)) and (fe != "simulate.py" or "simulation" in f):
                parts[part] = parts.get(part, 0.0) + ct / n * 1e3
    return parts


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one repetition; no irregular baseline, 10-span or "
                                                         "empty-cache cases")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions of each timed run (median)")
    ap.add_argument("--first-repeat", type=int, default=3,
                    help="first runs with an empty code cache per layout (median; fastest and slowest shown)")
    ap.add_argument("--baseline-rounds", type=int, default=3,
                    help="rounds of --repeat toolbox runs then one baseline run per base case (medians over all)")
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--readme", metavar="FILE", help="regenerate the Performance table in this README")
    ap.add_argument("--sweep-json", metavar="FILE", help="bench_sweep.py --json output to add to the table")
    ap.add_argument("--cvodes", action="store_true", help="also time the CVODES reference path (minutes)")
    ap.add_argument("--from-json", metavar="FILE", help="no measurement: the rows of an earlier --json run")
    a = ap.parse_args()
    if a.from_json:
        doc = json.loads(Path(a.from_json).read_text())
        ROWS.extend(doc["rows"])
        finish(a, doc["load_start"], doc["load_end"])
        return 0
    rep = 1 if a.quick else a.repeat
    load0 = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load0:.2f} at the start")
    print(f"{'case':<66} {'wall':>9} {'':<3} {'CPU':>9} {'ratio':>9} {'CPU ratio':>9}  {'target':<16} wall CPU")

    base = load_scenario()
    grades = ("none",) if a.quick else ("none", "normal")
    for grade in grades:
        sc = base.replace(grade=grade)
        t_tool, c_tool, c = against_baseline(sc, rep, 1 if a.quick else a.baseline_rounds)
        label = "smooth track" if grade == "none" else "normal irregularity"
        spread = f" (median of {c['rounds']}: {c['wall_min_s']:.2f}-{c['wall_max_s']:.2f} s)" if c["rounds"] > 1 else ""
        row(f"base case, {label}: solve_ivp RK45 baseline{spread}", c["wall_s"], "s", cpu=c["cpu_s"])
        rel = max(c["rel_deflection"], c["rel_gap"])
        row("  baseline peak deflection / gap vs toolbox, relative", rel, "-", "< 0.01", None, rel < 0.01)
        r_w, r_c = c["wall_s"] / t_tool, c["cpu_s"] / c_tool
        row(f"base case, {label}: Simulation(...).run(), cached", t_tool, "s", ">= 100x baseline", r_w, r_w >= 100,
            c_tool, r_c, r_c >= 100)
        if grade == "none":
            smooth, c_smooth = sc, c["cpu_s"]
    if a.quick:
        t_tool, c_tool, _ = whole_run(base, rep)
        row("base case, normal irregularity: Simulation(...).run(), cached", t_tool, "s", cpu=c_tool)
    t_norm, c_norm = t_tool, c_tool
    parts = time_split(base, 1 if a.quick else 5)
    for part, ms in parts.items():
        row(f"  split (CPU): {part}", ms, "ms")
    kernel_ms = time_split(smooth, 1 if a.quick else 5).get("compiled kernel", float("nan"))
    row("  smooth track: ceiling of the CPU ratio, every part but the compiled kernel free (CPU ms)", kernel_ms, "ms",
        "", None, None, None, c_smooth / (kernel_ms * 1e-3))

    train = load_scenario(models_dir() / "train_sec53.toml", overrides={"scenario.speed_kmh": 230.0})
    t_tr, c_tr, r = whole_run(train, rep)
    T = r.summary["simulated_time_s"]
    row("10 vehicles, 230 km/h, one 25 m span, cached: simulated / wall", t_tr, "s", ">= 3x real time", T / t_tr,
        T / t_tr >= 3, c_tr, T / c_tr, T / c_tr >= 3)

    build = child("import time\nfrom maglev_ctrl.simulation.simulate import Simulation\n"
                  "t0, c0 = time.perf_counter(), time.process_time(); sim = Simulation()\n"
                  "t1, c1 = time.perf_counter(), time.process_time(); sim.window_kernels()\n"
                  "OUT = {'setup_s': t1 - t0, 'build_s': time.perf_counter() - t1, "
                  "'cpu_s': time.process_time() - c0}")
    total = build["setup_s"] + build["build_s"]
    row("base case, fresh process, cached code: set-up + build", total, "s", "<= 1 s", None, total <= 1.0,
        build["cpu_s"], None, build["cpu_s"] <= 1.0)
    row("  of which the run's coupled kernels' build and code load", build["build_s"], "s")
    if not a.quick:
        sim = Simulation(base, compiled=False)
        t0, c0 = time.perf_counter(), time.process_time()
        sim.run()
        t_vm, c_vm = time.perf_counter() - t0, time.process_time() - c0
        row("base case through CasADi's virtual machine (no compiled code) / compiled", t_vm, "s", "", t_vm / t_norm,
            None, c_vm, c_vm / c_norm)
    if not a.quick:
        first_runs(a.first_repeat)
        shared_kernels()
        long_run(rep)
    magnet_and_delay(rep)
    if a.cvodes:
        cv = base.replace(integrator="cvodes", cvodes_rtol=1e-6)
        for label in ("first run (builds the symbolic Jacobian)", "second run"):
            t_cv, c_cv, _ = whole_run(cv, 1, warm_up=False)
            row(f"base case, CVODES reference (rtol 1e-6), {label} / compiled", t_cv, "s", "", t_cv / t_norm, None,
                c_cv, c_cv / c_norm)
    finish(a, load0, os.getloadavg()[0])
    return 0


def finish(a, load0: float, load1: float) -> None:
    """Write the JSON rows and the README table asked for."""
    if a.json:
        Path(a.json).write_text(json.dumps({"load_start": load0, "load_end": load1, "rows": ROWS}, indent=1))
    if a.readme:
        sweep = json.loads(Path(a.sweep_json).read_text()) if a.sweep_json else None
        write_readme(Path(a.readme), load0, load1, sweep)


START, END = "<!-- performance-table:start -->", "<!-- performance-table:end -->"


def write_readme(path: Path, load0: float, load1: float, sweep: dict | None) -> None:
    """Replace the block between the performance-table markers with this run's rows."""
    # the load at the end holds the benchmark's own last work (first runs' compilers, the
    # fresh processes of the memory rows): the start says whether the machine was quiet
    quiet = "quiet" if load0 < 1.5 else "shared with other work"
    lines = [f"Measured by `benchmarks/bench_simulate.py`{' and `benchmarks/bench_sweep.py`' if sweep else ''} on the "
             f"{os.cpu_count()}-core development machine, {quiet} (load average {load0:.1f} at the start, "
             f"{load1:.1f} at the end with the benchmark's own compilers and processes); every ratio against a "
             f"baseline timed in the same run.", "",
             "| case | wall | CPU | ratio (wall) | ratio (CPU) | target | wall, CPU |", "|---|---|---|---|---|---|---|"]
    g = lambda v, unit="": "" if v is None else f"{v:.3g}{unit}"  # noqa: E731
    verdict = lambda v: "" if v is None else ("meets" if v else "misses")  # noqa: E731
    for r in ROWS:
        verdicts = ", ".join(x for x in (verdict(r["ok"]), verdict(r["cpu_ok"])) if x)
        lines.append(f"| {r['case'].strip()} | {r['value']:.4g} {r['unit']} | {g(r['cpu'], ' s')} | {g(r['ratio'])} | "
                     f"{g(r['cpu_ratio'])} | {r['target']} | {verdicts} |")
    if sweep:
        means = ", means of the order parallel, one process, one process, parallel" if sweep.get("abba") else ""
        rounds = sweep.get("round_speedups") or []
        if len(rounds) > 1:
            means += (f"; the median of {len(rounds)} such measurements "
                      f"({', '.join(f'{x:.2f}x' for x in rounds)})")
        lines.append(f"| sweep of {sweep['runs']} runs (Sec. 5.3 train, 3D), {sweep['workers']} workers against one "
                     f"process{means} (load average {sweep['load_average_end']:.1f} at its end) | "
                     f"{sweep['parallel_s']:.1f} s against {sweep['serial_s']:.1f} s | | "
                     f"{sweep['speedup']:.3f} | | >= 1.9x | {'meets' if sweep['speedup'] >= 1.9 else 'misses'} |")
        lines.append(f"| sweep: each run's slowdown side by side; start-up and tail | "
                     f"{sweep['side_by_side_slowdown']:.3g}x; {sweep['startup_and_tail_s']:.1f} s | | | | | |")
    text = path.read_text()
    i, j = text.index(START) + len(START), text.index(END)
    path.write_text(text[:i] + "\n" + "\n".join(lines) + "\n" + text[j:])


def magnet_and_delay(rep: int) -> None:
    """The nonlinear magnet and the loop delay line against the linear base case (cached runs)."""
    from maglev_ctrl.config.params import default_params

    base = load_scenario()
    nonlinear = load_scenario(overrides={"scenario.magnet_model": "nonlinear"})
    delayed = default_params().with_overrides({"controller.loop_delay_s": 0.2e-3})
    times = {}
    for key, sc, p in (("lin", base, None), ("nl", nonlinear, None), ("del", base, delayed),
                       ("nld", nonlinear, delayed)):
        try:
            Simulation(sc, p).run()  # build and compile once
        except RuntimeError as exc:  # a kernel that cannot be built: say so, keep the other rows
            print(f"magnet and delay case {key!r} could not run: {str(exc).splitlines()[-1][:160]}", flush=True)
            return
        walls, cpus = [], []
        for _ in range(rep):
            t0, c0 = time.perf_counter(), time.process_time()
            Simulation(sc, p).run()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
        times[key] = (statistics.median(walls), statistics.median(cpus))
    (wl, cl), (wn, cn), (wd, cd), (wnd, cnd) = (times[k] for k in ("lin", "nl", "del", "nld"))
    row("base case, nonlinear magnet / linear", wn, "s", "<= 2x", wn / wl, wn / wl <= 2, cn, cn / cl, cn / cl <= 2)
    row("base case, linear, 0.2 ms delay line on all loops / undelayed", wd, "s", "", wd / wl, None, cd, cd / cl)
    row("  nonlinear + delay line / nonlinear (the delay line's own cost)", wnd, "s", "", wnd / wn, None, cnd,
        cnd / cn)


FIRST_RUNS = {  # layout -> the scenario's lines in a fresh process (sc: the scenario)
    "base case": "sc = load_scenario()",
    "Sec. 5.3 train, 10 vehicles": "sc = load_scenario(models_dir() / 'train_sec53.toml', "
                                   "overrides={'scenario.speed_kmh': 230.0})",
    "1 vehicle, 10 spans, 40 km/h": "sc = load_scenario(overrides={'scenario.layout.n_spans': 10, "
                                    "'scenario.speed_kmh': 40.0, 'scenario.layout.run_in_m': 10.0, "
                                    "'scenario.layout.run_out_m': 10.0})",
    "3-span continuous girder, FE, 60 modes": "sc = load_scenario(overrides={'scenario.layout.units': [{'type': "
                                              "'continuous', 'spans': [25.0, 25.0, 25.0], 'elements_per_span': 40, "
                                              "'n_modes': {'vertical': 20, 'lateral': 20, 'torsion': 20}}]})",
    # the train over many spans: a window of 6 units, each vehicle slot seeing its own 2, 16 slots
    "Sec. 5.3 train over 10 spans, 230 km/h": "sc = load_scenario(models_dir() / 'train_sec53.toml', overrides={"
                                              "'scenario.speed_kmh': 230.0, 'scenario.layout.n_spans': 10})",
    # two girder windows of different structure (simple + simple, simple + continuous): two kernels
    "mixed layout: 25 m and 30 m simple spans, 3-span continuous FE girder": (
        "sc = load_scenario(overrides={'scenario.layout.units': [{'type': 'simple'}, {'type': 'simple', "
        "'span_length': 30.0}, {'type': 'continuous', 'spans': [25.0, 25.0, 25.0], 'elements_per_span': 40, "
        "'n_modes': {'vertical': 20, 'lateral': 20, 'torsion': 20}}]})"),
}
_PRELUDE = ("import time, resource; t0 = time.perf_counter()\n"
            "from maglev_ctrl.config.params import models_dir\n"
            "from maglev_ctrl.config.scenario import load_scenario\n"
            "from maglev_ctrl.simulation.simulate import Simulation\n")
_CPU = ("sum(getattr(resource.getrusage(w), f) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN) "
        "for f in ('ru_utime', 'ru_stime'))")


def first_runs(repeat: int) -> None:
    """The first run of each layout of :data:`FIRST_RUNS` in a fresh process with an empty
    code cache: its imports, set-up, compiles and the run, wall time against the target
    (the CPU time, the C compilers' included, is larger: they run side by side).  Each
    layout ``repeat`` times, in rounds over all layouts (a drift of the machine's speed
    spreads over all of them), the median against the target and the fastest and slowest
    in the row."""
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in FIRST_RUNS}
    for _ in range(repeat):
        for label, line in FIRST_RUNS.items():
            with tempfile.TemporaryDirectory() as empty:
                first = child(_PRELUDE + line + "\nSimulation(sc).run(); OUT = {'wall_s': time.perf_counter() - t0, "
                              f"'cpu_s': {_CPU}}}", {"MAGLEV_CTRL_CACHE": empty})
            times[label].append((first["wall_s"], first["cpu_s"]))
    for label, got in times.items():
        walls = [w for w, _ in got]
        wall, cpu = statistics.median(walls), statistics.median(c for _, c in got)
        spread = f"median of {len(got)}: {min(walls):.1f}-{max(walls):.1f} s; " if len(got) > 1 else ""
        # the target is the time a user waits; the CPU time, with the compilers that run
        # side by side on the cores, is shown beside it
        row(f"{label}, first run, fresh process, empty code cache ({spread}CPU: with the C compilers)", wall,
            "s", "<= 10 s", None, wall <= 10.0, cpu)


def shared_kernels() -> None:
    """How many coupled-step libraries one code cache holds after the 1-vehicle base case,
    a k4 sweep of it (2 gains), the Sec. 5.3 train and the 10-span layout, run one after
    another in one process from an empty cache (the speed issue's aim: one per vehicle
    model)."""
    code = (_PRELUDE + "import re\nfrom pathlib import Path\nfrom maglev_ctrl.config.load import load_config\n"
            "from maglev_ctrl.simulation.codegen import cache_dir\n"
            "count = lambda: len([p for p in Path(cache_dir()).glob('maglev_*.so') "
            "if re.fullmatch(r'maglev_[0-9a-f]{20}_[0-9]+(_n[0-9a-f]{10})?\\.so', p.name)])\nOUT = {}\n")
    steps = [("base case", FIRST_RUNS["base case"]),
             ("k4 sweep (22000, 30000 N/m)", "for k4 in (22000.0, 30000.0):\n"
              "    cfg = load_config(None, overrides={'controller.k4': k4}); Simulation(cfg.scenario, cfg.params).run()"),
             *[(k, FIRST_RUNS[k]) for k in ("Sec. 5.3 train, 10 vehicles", "1 vehicle, 10 spans, 40 km/h")]]
    for label, line in steps:
        run = "" if label.startswith("k4") else "\nSimulation(sc).run()"
        code += f"{line}{run}\nOUT[{label!r}] = count()\n"
    with tempfile.TemporaryDirectory() as empty:
        counts = child(code, {"MAGLEV_CTRL_CACHE": empty})
    counts.pop("rss_mb", None)
    for label, n in counts.items():
        row(f"  coupled-step libraries in one code cache, cumulative, after the {label}", n, "", "1 (one kernel)",
            None, n == 1)


def long_run(rep: int) -> None:
    """The 10-span cases: one vehicle at 40 km/h (cached) and the peak RSS of 10 vehicles."""
    spans = load_scenario(overrides={"scenario.layout.n_spans": 10, "scenario.speed_kmh": 40.0,
                                     "scenario.layout.run_in_m": 10.0, "scenario.layout.run_out_m": 10.0})
    t0 = time.perf_counter()
    res = Simulation(spans).run()
    row("1 vehicle, 10 spans, 40 km/h: first run in this process", time.perf_counter() - t0, "s")
    t_sp, c_sp, res = whole_run(spans, 1, warm_up=False)
    T = res.summary["simulated_time_s"]
    row("1 vehicle, 10 spans, 40 km/h, cached: wall / simulated time", t_sp, "s", "<= 0.25", t_sp / T,
        t_sp / T <= 0.25, c_sp, c_sp / T, c_sp / T <= 0.25)
    code = ("import sys\n"
            "from maglev_ctrl.config.params import models_dir\n"
            "from maglev_ctrl.config.scenario import load_scenario\n"
            "from maglev_ctrl.simulation.simulate import Simulation\n"
            "sc = load_scenario(models_dir() / 'train_sec53.toml', overrides={'scenario.speed_kmh': 230.0, "
            "'scenario.layout.n_spans': 10})\n"
            "r = Simulation(sc, stream_to=sys.argv[1] if len(sys.argv) > 1 else None).run()\n"
            "OUT = {'simulated_s': r.summary['simulated_time_s'], "
            "'result_mb': sum(v.nbytes for v in r.channels.values()) / 2**20}")
    t0 = time.perf_counter()
    rss = child(code)
    row("10 vehicles, 10 spans, 230 km/h: wall time of the fresh process (this run's code cache)",
        time.perf_counter() - t0, "s")
    row("10 vehicles, 10 spans: stored channels", rss["result_mb"], "MB")
    row("10 vehicles, 10 spans: peak RSS of the process", rss["rss_mb"], "MB", "<= 1024 MB", None,
        rss["rss_mb"] <= 1024)
    with tempfile.TemporaryDirectory() as tmp:
        streamed = child(code, args=[str(Path(tmp) / "run")])
    row("10 vehicles, 10 spans, histories streamed to disk: peak RSS", streamed["rss_mb"], "MB", "<= 1024 MB",
        None, streamed["rss_mb"] <= 1024)


if __name__ == "__main__":
    sys.exit(main())

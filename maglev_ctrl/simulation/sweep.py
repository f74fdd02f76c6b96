"""Parameter sweeps of the coupled simulation: a scenario over a list of speeds (and any
further scenario or parameter keys as extra axes), run in parallel processes.

Every run is one row of a CSV table, appended as one complete line as soon as the run
finishes, so an interrupted sweep loses nothing and its table stays readable
(``pandas.read_csv``); at the end the table is rewritten sorted by the axes.  A table has
an *identity*: the SHA-256 of the scenario file's and every parameter file's contents,
every common override, the axis keys, the channels and the code version.
``resume=True`` runs only the rows that are missing, and refuses (naming what differs)
a table of another identity.  The whole sweep is checked before the first run: speeds,
axis keys and values, channels, and every pre-run check of the base configuration.

A run that fails (a configuration error, or a physically invalid result such as gap
contact) is recorded with its status and reason and does not stop the sweep.  Each worker
process builds (and compiles) a model once and reuses it for all its runs, also across
controller constants (``controller.k4``, ``controller.T1``, ...): they are runtime data of
the compiled step, so a gain sweep compiles as much as one run.  A row holds
the run's overrides, its status, its summaries (:data:`~maglev_ctrl.simulation.channels.
SWEEP_SUMMARY_KEYS`) and the absolute maxima of the channels asked for; ``sweep.json``
beside the table records the identity, the base scenario, the parameters and the axes.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from .. import __version__
from ..config.load import Config, check_keys, load_config
from ..config.params import ParameterError, parse_set_option
from .atomic import append_line, atomic_write
from .channels import SWEEP_SUMMARY_KEYS, unrecorded_summaries

__all__ = ["SweepSpec", "SweepPlan", "parse_range", "parse_axis", "prepare_sweep", "run_sweep", "read_table",
           "longest_first", "run_id", "worker_start_method", "SUMMARY_KEYS"]

SUMMARY_KEYS = SWEEP_SUMMARY_KEYS
DEFAULT_CHANNELS = ("span1.mid.deflection", "span1.mid.acceleration", "span1.quarter.deflection",
                    "span1.quarter.acceleration")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
TABLE, META = "sweep.csv", "sweep.json"


def parse_range(text: str) -> list[float]:
    """``"20:500:10"`` (start:stop:step, stop included) or ``"100,200,300"``: speeds > 0 in km/h."""
    from ..design.options import parse_speeds

    return list(parse_speeds(text))


def parse_axis(text: str) -> tuple[str, tuple[Any, ...]]:
    """``"KEY=V1,V2"`` (values as TOML literals, a bare word is a string)."""
    if "=" not in text:
        raise ParameterError(f"--axis: {text!r} has no '='; expected KEY=V1,V2,... e.g. "
                             f"scenario.irregularity.grade=good,normal,poor")
    key, vals = (x.strip() for x in text.split("=", 1))
    values = tuple(parse_set_option(f"{key}={v}")[1] for v in vals.split(",") if v.strip())
    if not values:
        raise ParameterError(f"--axis: {text!r} has no values; expected KEY=V1,V2,...")
    return key, values


@dataclass(frozen=True)
class SweepSpec:
    """What to sweep: ``speeds_kmh`` times every combination of ``axes`` (key -> values;
    scenario keys ``scenario.*`` or parameter keys), on top of a base configuration
    (``config``, or loaded from ``scenario_file``, ``param_files`` and ``base_overrides``).
    ``channels``: result channels whose absolute maxima go into the table (e.g.
    ``span1.quarter.deflection``, ``vehicle1.cabin.acc_z``).  Checked on construction."""

    speeds_kmh: tuple[float, ...]
    scenario_file: str | None = None
    param_files: tuple[str, ...] = ()
    base_overrides: tuple[str, ...] = ()  # --set strings applied to every run
    axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    channels: tuple[str, ...] = DEFAULT_CHANNELS
    config: Config | None = None

    def __post_init__(self):
        if self.config is None:
            object.__setattr__(self, "config", load_config(self.scenario_file, self.param_files, self.base_overrides))
        speeds = tuple(float(v) for v in self.speeds_kmh)
        if not speeds or not all(math.isfinite(v) and v > 0 for v in speeds):
            raise ParameterError(f"--speeds: values {list(speeds)}; expected one or more finite speeds > 0 in km/h")
        object.__setattr__(self, "speeds_kmh", speeds)
        keys = [k for k, _ in self.axes]
        if len(set(keys)) != len(keys) or "scenario.speed_kmh" in keys:
            raise ParameterError(f"--axis: keys {keys}; expected each key once and not scenario.speed_kmh "
                                 f"(use --speeds)")
        check_keys(keys, self.config)
        for k, values in self.axes:
            for v in values:
                try:
                    self.config.with_overrides({k: v})
                except ParameterError as exc:
                    raise ParameterError(f"--axis {k}: value {v!r}: {exc}") from None
        if not self.channels:
            raise ParameterError("--channel: no channel; expected at least one channel name")

    @classmethod
    def from_options(cls, config: Config, speeds: str, axes: Iterable[str] = (),
                     channels: Sequence[str] = ()) -> "SweepSpec":
        """A spec from the command line's texts (``--speeds``, ``--axis``, ``--channel``)."""
        return cls(tuple(parse_range(speeds)), axes=tuple(parse_axis(a) for a in axes),
                   channels=tuple(channels) or DEFAULT_CHANNELS, config=config)

    def runs(self) -> list[dict[str, Any]]:
        """Every run's overrides (key -> value), in a fixed order."""
        keys = [k for k, _ in self.axes]
        combos = itertools.product(*[v for _, v in self.axes]) if self.axes else [()]
        return [{"scenario.speed_kmh": v, **dict(zip(keys, combo))} for combo in combos for v in self.speeds_kmh]

    def identity(self) -> dict[str, Any]:
        """Everything that makes a row, by content (speeds and axis values are the rows' own
        coordinates and may grow on resume)."""
        return {"inputs": self.config.identity(), "axes": [k for k, _ in self.axes], "channels": list(self.channels),
                "version": __version__}

    def identity_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True, default=str).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        files = self.config.inputs
        return {"speeds_kmh": list(self.speeds_kmh),
                "scenario_file": next((f for r, f, _ in files if r == "scenario"), None),
                "param_files": [f for r, f, _ in files if r == "params"],
                "base_overrides": [[k, v] for k, v in self.config.overrides],
                "axes": {k: list(v) for k, v in self.axes}, "channels": list(self.channels)}


def run_id(overrides: Mapping[str, Any], spec: SweepSpec | None = None) -> str:
    """Identity of a run: its overrides and the sweep's identity (:meth:`SweepSpec.identity`)."""
    base = spec.identity_hash() if spec is not None else ""
    return hashlib.sha1(json.dumps([base, overrides], sort_keys=True, default=str).encode()).hexdigest()[:12]


def _comfort(res, s: dict) -> None:
    """Ride comfort of vehicle 1 into the summaries: ISO 2631-1 weighted RMS (W_k vertical,
    W_d lateral) and Sperling's W_z at the cabin centre."""
    from ..analysis.comfort import sperling_index, weighted_rms

    dt = float(res.time[1] - res.time[0]) if len(res.time) > 1 else float("nan")
    for key, ch, wname in (("cabin_wk_rms_ms2", "vehicle1.cabin.acc_z", "Wk"),
                           ("cabin_wd_rms_ms2", "vehicle1.cabin.acc_y", "Wd")):
        s[key] = weighted_rms(res.channels[ch], dt, wname) if ch in res.channels and len(res.time) > 1 else float("nan")
    acc = res.channels.get("vehicle1.cabin.acc_z")
    s["cabin_sperling_wz_vertical"] = sperling_index(acc, dt) if acc is not None and len(acc) > 16 else float("nan")


def run_one(spec: SweepSpec, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """One run of the sweep (in whatever process calls it): a table row."""
    from .simulate import Simulation

    t0 = time.perf_counter()
    row: dict[str, Any] = {"run_id": run_id(overrides, spec), **dict(overrides)}
    try:
        cfg = spec.config.with_overrides(overrides)
        res = Simulation(cfg.scenario, cfg.params).run()
    except (ParameterError, ValueError) as exc:
        row.update(status="failed", reason=str(exc), wall_s=time.perf_counter() - t0)
        return row
    if not res.complete:  # interrupted (Ctrl-C): a partial run is no row; the sweep stops, --resume redoes it
        raise KeyboardInterrupt(f"run {row['run_id']} interrupted")
    s = dict(res.summary)
    row["status"] = "ok" if s.get("physically_valid", True) else "invalid"
    row["reason"] = "; ".join(m for m in res.messages if "physically invalid" in m)
    _comfort(res, s)
    for k in SUMMARY_KEYS:
        row[k] = s.get(k, float("nan"))
    for ch in spec.channels:
        row[f"max_abs:{ch}"] = float(np.max(np.abs(res.channels[ch]))) if ch in res.channels else float("nan")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _columns(spec: SweepSpec) -> list[str]:
    return (["run_id", "scenario.speed_kmh"] + [k for k, _ in spec.axes] + ["status", "reason"] + list(SUMMARY_KEYS)
            + [f"max_abs:{c}" for c in spec.channels] + ["wall_s"])


def _csv_line(values: Sequence[Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def read_table(path: str | Path) -> list[dict[str, str]]:
    """The rows of a table as strings (a last line without its newline, left by a killed
    writer, is not a row)."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    return list(csv.DictReader(io.StringIO(text)))


@dataclass
class SweepPlan:
    """A checked sweep bound to its output folder: what runs and what is already done."""

    spec: SweepSpec
    out: Path
    columns: list[str]
    runs: list[dict[str, Any]]
    done: dict[str, dict] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)  # earlier files of the toolbox cleared from the folder

    @property
    def table_path(self) -> Path:
        return self.out / TABLE

    @property
    def identity(self) -> dict[str, Any]:
        return self.spec.identity()

    @property
    def todo(self) -> list[dict[str, Any]]:
        return [r for r in self.runs if run_id(r, self.spec) not in self.done]


def _differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    what = []
    oi, ni = old.get("inputs", {}), new["inputs"]
    of = {(f["role"], f["name"]): f["sha256"][:12] for f in oi.get("files", [])}
    nf = {(f["role"], f["name"]): f["sha256"][:12] for f in ni["files"]}
    for k in sorted(set(of) | set(nf)):
        if of.get(k) != nf.get(k):
            what.append(f"{k[0]} file {k[1]} (table: sha256 {of.get(k, 'none')}, now {nf.get(k, 'none')})")
    if oi.get("defaults_sha256") != ni["defaults_sha256"]:
        what.append("the packaged default files (models/)")
    if oi.get("overrides") != ni["overrides"]:
        what.append(f"--set (table: {oi.get('overrides')}, now {ni['overrides']})")
    for key in ("axes", "channels", "version"):
        if old.get(key) != new[key]:
            what.append(f"{key} (table: {old.get(key)}, now {new[key]})")
    return "; ".join(what) or "the identity"


def _resume(plan: SweepPlan) -> None:
    meta_path = plan.out / META
    try:
        old = json.loads(meta_path.read_text())["identity"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ParameterError(f"{meta_path}: missing or without an identity; expected the sweep.json of a sweep to "
                             f"resume (or run without --resume into a new folder)") from None
    if old != plan.identity:
        raise ParameterError(f"{plan.table_path}: --resume of a table made with other inputs: "
                             f"{_differences(old, plan.identity)}; expected the same sweep, or a new output folder")
    with open(plan.table_path, newline="") as fh:
        header = next(csv.reader(fh), [])
    if header != plan.columns:
        raise ParameterError(f"{plan.table_path}: header has other columns than this sweep; expected the same "
                             f"sweep, or a new output folder")
    with open(plan.table_path, "rb+") as fh:  # drop a torn last line (a writer killed mid-row)
        data = fh.read()
        if data and not data.endswith(b"\n"):
            fh.truncate(data.rfind(b"\n") + 1)
    plan.done = {r["run_id"]: r for r in read_table(plan.table_path)}


def prepare_sweep(spec: SweepSpec, out_dir: str | Path, resume: bool = False,
                  check: Callable[[Config], Any] | None = None) -> SweepPlan:
    """Check everything before the first run and set up the output folder.

    ``check(config)``: the pre-run checks of the base configuration (default:
    :func:`~maglev_ctrl.simulation.prerun.check_sweep`)."""
    from .output import MANIFEST, check_output_dir, write_json
    from .prerun import check_sweep

    folder = check_output_dir(out_dir)
    (check or (lambda c: check_sweep(c, spec.axes, spec.channels)))(spec.config)
    plan = SweepPlan(spec, folder.path, _columns(spec), spec.runs())
    if resume and plan.table_path.exists():
        _resume(plan)
    else:
        for name in folder.earlier:
            (folder.path / name).unlink(missing_ok=True)
        plan.removed = list(folder.earlier)
        with atomic_write(plan.table_path) as fh:
            fh.write(_csv_line(plan.columns))
    meta = {"version": __version__, "identity": spec.identity(), "spec": spec.to_dict(), "columns": plan.columns,
            # the common configuration in full: every parameter and scenario value before the axes apply
            "params": spec.config.params.to_dict(), "scenario": spec.config.scenario.to_dict(),
            # columns that hold NaN because the base configuration does not record what they need
            "not_available": unrecorded_summaries(spec.config.scenario.vehicle_channels, SUMMARY_KEYS)}
    if not any(r == "scenario" for r, _, _ in spec.config.inputs):
        meta["scenario"]["source"] = "built-in base_case.toml"
    write_json(plan.out / META, meta)
    write_json(plan.out / MANIFEST, {"files": [TABLE, META, "sweep.png", "sweep_checks.png"], "state": "sweep"})
    return plan


def _cost(spec: SweepSpec, overrides: Mapping[str, Any]) -> float:
    """A run's relative cost: vehicle-steps, (track + train length) / speed / dt times the
    number of vehicles (a parked run: its duration); infinite for a configuration that
    fails to load (it fails at once in its worker)."""
    try:
        cfg = spec.config.with_overrides(overrides)
    except (ParameterError, ValueError):
        return math.inf
    sc, p = cfg.scenario, cfg.params
    if sc.speed > 0:
        span = p["guideway.span_length"] if "guideway.span_length" in p else 25.0
        length = sc.run_in_m + sc.run_out_m + max(sc.n_spans, len(sc.units)) * span
        t_end = (length + (sc.n_vehicles - 1) * sc.vehicle_spacing_m) / sc.speed + sc.extra_time_s
    else:
        t_end = sc.duration_s
    return t_end / sc.dt_s * sc.n_vehicles


def longest_first(spec: SweepSpec, runs: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The runs ordered by estimated cost (:func:`_cost`), the longest first, so that the
    workers finish together (at 20 km/h a run of the Sec. 5.3 train costs 25 times one at
    500 km/h)."""
    return sorted(runs, key=lambda r: -_cost(spec, r))


def _execute(plan: SweepPlan, workers: int, client, record: Callable[[dict], None]) -> None:
    todo, spec = plan.todo, plan.spec
    if workers > 1 or client is not None:
        todo = longest_first(spec, todo)
    if client is not None:
        from dask.distributed import as_completed as dask_completed

        for fut in dask_completed([client.submit(run_one, spec, r, pure=False) for r in todo]):
            record(fut.result())
    elif workers <= 1:
        for r in todo:
            record(run_one(spec, r))
    else:
        _run_local_pool(spec, todo, workers, record)


class _Dispatch:
    """The runs still to do, handed out one at a time to the calling process and to the
    thread that keeps the worker processes fed, and the rows they bring back (recorded one
    at a time, as each run finishes)."""

    def __init__(self, spec: SweepSpec, runs: Sequence[Mapping[str, Any]], record: Callable[[dict], None]):
        self.spec = spec
        self._runs = iter(runs)
        self.left = len(runs)  # runs not handed out yet
        self._take_lock, self._record_lock = threading.Lock(), threading.Lock()
        self._record = record
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def take(self) -> Mapping[str, Any] | None:
        if self.stop.is_set():
            return None
        with self._take_lock:
            r = next(self._runs, None)
            self.left -= r is not None
            return r

    def record(self, row: dict) -> None:
        with self._record_lock:
            self._record(row)

    def feed(self, ex: ProcessPoolExecutor, n_workers: int, running: Iterable = ()) -> None:
        """Keep the ``n_workers`` processes of ``ex`` busy, starting from the futures
        ``running``, and record each row as it comes.  While many runs are left, a worker has
        its next run waiting in its queue (two in flight each), so it never idles while this
        process, busy with a run of its own, takes its time to hand over the next one; near
        the end one each, so that the last runs go to whoever is free first."""
        running = set(running)
        try:
            while True:
                while len(running) < n_workers * (2 if self.left > 2 * n_workers else 1) \
                        and (r := self.take()) is not None:
                    running.add(ex.submit(_worker_run, self.spec, r))
                if not running:
                    return
                done, running = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    self.record(fut.result())
        except BaseException as exc:  # noqa: BLE001 - handed to the calling thread, which re-raises it
            self.error = self.error or exc
            self.stop.set()
            for fut in running:
                fut.cancel()


_IN_RUN = [False]  # in a spawned worker: True while it runs a run


def worker_start_method() -> str:
    """How :func:`run_sweep` starts its local worker processes: ``"fork"`` on Linux when
    this process runs a single thread, else ``"spawn"``.

    A forked worker starts warm, as a copy of this process (modules imported, compiled code
    loaded, models built): measured on the 2-core development machine, the 49-run Sec. 5.3
    sweep on 2 workers lost 0.1 s to start-up and tail forked against 0.6-0.8 s spawned (a
    spawned worker imports and loads for about 1.4 s before its first run).  A fork copies
    only the calling thread, so a lock held by any other thread (a notebook kernel's, a
    Dask client's, a progress bar's monitor) would stay locked in the child for ever:
    with other threads running, and on other systems (macOS, Windows), workers are
    spawned."""
    import multiprocessing as mp

    if sys.platform.startswith("linux") and threading.active_count() == 1 and "fork" in mp.get_all_start_methods():
        return "fork"
    return "spawn"


def _worker_start() -> None:
    """Initializer of a worker.  It was started with SIGINT ignored (so that a Ctrl-C while
    it imports prints no traceback); now a Ctrl-C interrupts the run it is busy with (the
    run stops, as in one process, and is no row), and is ignored between runs, where the
    calling process decides (it hands out no more runs).  BLAS keeps one thread for the
    worker's life (a forked worker loaded its BLAS before the thread variables were set)."""
    signal.signal(signal.SIGINT, _worker_sigint)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return
    threadpool_limits(limits=1, user_api="blas")


def _worker_sigint(signum, frame) -> None:  # noqa: ARG001
    if _IN_RUN[0]:
        raise KeyboardInterrupt


def _worker_run(spec: SweepSpec, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`run_one` in a spawned worker."""
    _IN_RUN[0] = True
    try:
        return run_one(spec, overrides)
    finally:
        _IN_RUN[0] = False


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored within the block (main thread only: elsewhere signals are as before);
    a process started inside inherits the disposition."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_local_pool(spec: SweepSpec, todo: Sequence[Mapping[str, Any]], workers: int,
                    record: Callable[[dict], None]) -> None:
    """The runs on ``workers`` processes: this one and ``workers - 1`` started ones
    (:func:`worker_start_method`).  This process takes runs itself because it is warm (its
    modules imported, its compiled code loaded), while a spawned process first spends about
    1.4 s importing and loading before its first run (0.8 s of imports, 0.6 s of first-run
    loading on the 2-core development machine)."""
    import multiprocessing as mp

    d = _Dispatch(spec, todo, record)
    n_spawn = workers - 1
    # one BLAS thread per worker: the workers are the parallelism (measured: with the
    # default of one BLAS thread per core, 2 workers on 2 cores were no faster than 1);
    # this process's runs keep BLAS on one thread themselves (simulation.blas)
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        # the method is chosen before the first submit: a forking pool starts all its
        # workers then, from this (single) thread, before its own manager thread
        with ProcessPoolExecutor(max_workers=n_spawn, mp_context=mp.get_context(worker_start_method()),
                                 initializer=_worker_start) as ex:
            with _sigint_ignored():  # the first submit starts the worker processes
                first = [ex.submit(_worker_run, spec, r) for r in (d.take() for _ in range(n_spawn)) if r is not None]
            feeder = threading.Thread(target=d.feed, args=(ex, n_spawn, first), name="sweep-feeder", daemon=True)
            feeder.start()
            try:
                while (r := d.take()) is not None:
                    d.record(run_one(spec, r))
            except BaseException:
                d.stop.set()
                raise
            finally:
                feeder.join()
            if d.error is not None:
                raise d.error
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _typed(plan: SweepPlan, row: Mapping[str, str]) -> dict[str, Any]:
    """A table row with numbers as numbers (axis values as given in the spec)."""
    axis_values = {k: {str(v): v for v in vals} for k, vals in plan.spec.axes}
    out: dict[str, Any] = {}
    for k, v in row.items():
        if k in axis_values:
            out[k] = axis_values[k].get(v, v)
        elif k in ("run_id", "status", "reason"):
            out[k] = v
        else:
            try:
                out[k] = float(v)
            except (TypeError, ValueError):
                out[k] = v
    return out


def _sort_key(plan: SweepPlan):
    keys = [k for k, _ in plan.spec.axes] + ["scenario.speed_kmh"]

    def key(r):
        return tuple((0, v, "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, str(v))
                     for v in (r.get(k) for k in keys))
    return key


def run_sweep(spec: SweepSpec | SweepPlan, out_dir: str | Path | None = None, workers: int = 1, resume: bool = False,
              client=None, on_row: Callable[[dict], None] | None = None) -> list[dict[str, Any]]:
    """Run the sweep into ``out_dir/sweep.csv`` and return the table sorted by the axes
    (numbers as floats).

    ``workers`` local processes (1: in this process); ``client``: a
    ``dask.distributed.Client`` to run on instead.  ``on_row(row)`` is called after each
    finished run (progress).  Without ``resume`` an existing table is replaced.  A
    :class:`SweepPlan` from :func:`prepare_sweep` may be passed instead of a spec.  The
    library prints nothing (the command line draws progress from ``on_row``)."""
    plan = spec if isinstance(spec, SweepPlan) else prepare_sweep(spec, out_dir, resume)

    def record(row):
        append_line(plan.table_path, _csv_line([row.get(c, "") for c in plan.columns]))
        plan.done[row["run_id"]] = row
        if on_row:
            on_row(row)

    _execute(plan, workers, client, record)
    unique = {r["run_id"]: r for r in read_table(plan.table_path)}  # a row once, even if written twice
    rows = sorted((_typed(plan, r) for r in unique.values()), key=_sort_key(plan))
    with atomic_write(plan.table_path) as fh:
        fh.write(_csv_line(plan.columns))
        for r in rows:
            fh.write(_csv_line([r.get(c, "") for c in plan.columns]))
    return rows

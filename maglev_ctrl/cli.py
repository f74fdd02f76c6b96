"""The ``maglev-ctrl`` command: argument parsing and printing over the Python API.

Exit status: 0 done; 1 done but physically invalid (gap contact or gap >= 2 z_o, or an
unstable vehicle in ``stability``); 2 bad input (one line on stderr naming the file, key,
value or option and what was expected, before any long work) or an output location that
cannot be used; 3 internal error (one line with a hint to report it; ``--debug`` shows
the traceback); 130 interrupted (what was finished is kept and written).

With ``--json`` stdout holds exactly one JSON document; progress, notes and warnings go
to stderr (``--quiet`` silences progress and notes).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import traceback
import warnings
from pathlib import Path

from .config.params import ParameterError
from .simulation.simulate import SimulationError

EXIT_OK, EXIT_INVALID, EXIT_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
ISSUES_URL = "the project's issue tracker"


def _emit(args, text: str) -> None:
    """The JSON document, to the real stdout (with ``--json`` anything else the libraries
    print goes to stderr, see :func:`main`)."""
    print(text, file=getattr(args, "stdout", None) or sys.stdout, flush=True)


def _dumps(doc) -> str:
    from .simulation.results import jsonable

    return json.dumps(jsonable(doc), indent=1)


# --------------------------------------------------------------------------- progress and messages
class _Progress:
    """A tqdm bar on stderr fed by a library ``on_progress(fraction)`` callback (or nothing)."""

    def __init__(self, enabled: bool, desc: str, total: float = 100.0, unit: str = "%"):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            # no monitor thread (it only adjusts the refresh of a stalled bar; this one is
            # fed by callbacks): a sweep forks its workers only from a single-threaded process
            tqdm.monitor_interval = 0
            self.bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} {postfix}")

    def fraction(self, f: float, text: str = "") -> None:
        if self.bar is not None:
            self.bar.update(max(0.0, 100.0 * f - self.bar.n))
            if text:
                self.bar.set_postfix_str(text, refresh=True)

    def step(self, text: str = "") -> None:
        if self.bar is not None:
            self.bar.update(1)
            if text:
                self.bar.set_postfix_str(text, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.refresh()  # the last state (100 %, or where an interrupt stopped it) is shown
            self.bar.close()


def _progress_enabled(args) -> bool:
    return not getattr(args, "quiet", False) and (getattr(args, "progress", False) or sys.stderr.isatty())


def _note(args, text: str) -> None:
    if not getattr(args, "quiet", False):
        print(f"maglev-ctrl: {text}", file=sys.stderr)


@contextlib.contextmanager
def _sigint_deferred():
    """Hold SIGINT while files are written, so an interrupt cannot leave half a folder;
    yields a list that holds True if an interrupt arrived (the caller exits 130)."""
    got: list[bool] = []
    try:
        old = signal.signal(signal.SIGINT, lambda *_: got.append(True))
    except ValueError:  # not the main thread
        yield got
        return
    try:
        yield got
    finally:
        signal.signal(signal.SIGINT, old)


# ---- stability --on-guideway (the vehicle frozen on the flexible girder)
def _parse_positions(args) -> tuple[list[float] | None, bool]:
    """``--position X`` or ``--positions A:B:N`` -> (positions or None for midspan, is a scan)."""
    if args.position is not None and args.positions is not None:
        raise ParameterError("--position and --positions: give one of them, not both")
    if args.positions is None:
        return (None if args.position is None else [args.position]), False
    parts = args.positions.split(":")
    try:
        a, b, n = float(parts[0]), float(parts[1]), int(parts[2])
        if len(parts) != 3 or n < 2:
            raise ValueError
    except (ValueError, IndexError):
        raise ParameterError(f"--positions: value {args.positions!r}; expected A:B:N with numbers A, B (m) and an "
                             f"integer N >= 2") from None
    import numpy as np

    return list(np.linspace(a, b, n)), True


def _parse_speeds(text: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if not v or any(not (x >= 0) for x in v):
        raise ParameterError(f"--speed-kmh: value {text!r}; expected a speed >= 0 in km/h, or a comma-separated list")
    return v


def _stability_on_guideway(args, folder) -> int:
    from .analysis import guideway_stability as gs
    from .analysis import plots

    if args.model == "single_loop":
        raise ParameterError("--model single_loop: the single loop has no guideway interface; expected --model 3d "
                             "or 2d with --on-guideway")
    cfg = _config(args).with_overrides({"scenario.model": args.model})
    sc, p = cfg.scenario, cfg.params
    positions, scan = _parse_positions(args)
    speeds = _parse_speeds(args.speed_kmh)
    if sc.rigid_track or sc.n_spans < 1:
        raise ParameterError(f"{sc.source}: key 'scenario.layout.rigid_track'/'n_spans': the on-guideway analysis "
                             f"needs at least one flexible span; expected rigid_track = false and n_spans >= 1")
    if scan or len(speeds) > 1:
        if positions is None:
            positions = [0.5 * p["guideway.span_length"]]
        res = gs.position_scan(sc, p, positions, speeds, multiloop=not args.no_disk_margin)
        doc = res.to_dict()
        if args.json:
            _emit(args, _dumps(doc))
        else:
            print(f"on-guideway scan: {len(positions)} position(s) x {len(speeds)} speed(s); "
                  + ("STABLE everywhere" if doc["stable"] else "UNSTABLE somewhere"))
            print(f"{'x [m]':>8} {'V [km/h]':>9} {'abscissa':>10} {'min zeta girder':>15} {'disk margin':>11}")
            for j, v in enumerate(res.speeds_kmh):
                for i, x in enumerate(res.positions_m):
                    print(f"{x:8.3f} {v:9.1f} {res.spectral_abscissa[i, j]:10.4f} "
                          f"{res.least_girder_damping[i, j]:15.5f} {res.disk_margin[i, j]:11.4f}")
        figs = {"on_guideway_scan.png": plots.scan_plot(res)} if folder is not None else {}
        ok = doc["stable"]
    else:
        x = positions[0] if positions else 0.5 * p["guideway.span_length"]
        cm = gs.on_guideway_model(sc, p, x, speeds[0] / 3.6)
        rep = gs.guideway_stability_report(cm, [x], speeds[0], margins=True, multiloop=not args.no_disk_margin)
        if args.json:
            _emit(args, _dumps(rep.to_dict()))
        else:
            r = rep.report
            print(f"{cm.vehicle.kind} vehicle on the guideway at x = {x:g} m, {speeds[0]:g} km/h: {cm.n_states} "
                  f"states, {'STABLE' if r.stable else 'UNSTABLE'} (spectral abscissa {r.spectral_abscissa:.4f} 1/s)")
            print("\nCoupled poles up to 30 Hz (one of each complex pair):")
            print(r.pole_table())
            print("\nGirder modes with the vehicle on them:")
            print(rep.girder_table())
            print("\nLevitation-loop margins with the girder in the loop:")
            print(r.margin_table())
        figs = {"poles.png": plots.pole_map(rep.report), "margins.png": plots.margin_chart(rep.report)} \
            if folder is not None else {}
        ok = rep.stable
    if folder is not None:
        from .simulation.output import write_figures

        with _sigint_deferred():
            done = write_figures(folder, figs)
        _note(args, f"wrote {len(done['files'])} figures to {folder.path}" + _removed_text(done))
    return EXIT_OK if ok else EXIT_INVALID
# ---- end stability --on-guideway


# ---- stability --map (the study over the guideway design space)
def _stability_map(args, folder) -> int:
    from .analysis import stability_map as sm
    from .simulation.output import check_output_file

    if args.model != "3d":
        raise ParameterError(f"--model {args.model}: the stability map is of the 3D vehicle; expected --model 3d "
                             f"with --map")
    cfg = _config(args)
    csv_path = check_output_file(args.map_csv) if args.map_csv else None
    spec = sm.MapSpec.coarse() if args.map == "coarse" else sm.MapSpec()
    bar = _Progress(_progress_enabled(args), f"stability map ({args.map} grid)")
    try:
        res = sm.stability_map(spec, cfg.params, cfg.scenario, on_progress=bar.fraction)
    finally:
        bar.close()
    doc = res.summary()
    if args.json:
        _emit(args, _dumps(doc))
    else:
        print(f"stability map, {doc['points']} points: {doc['stable_points']} stable; without delay "
              f"{'all stable' if doc['stable_without_delay'] else 'NOT all stable'}")
        print(f"critical loop delay: rigid track {doc['rigid_critical_delay_s'] * 1e3:.4f} ms; on the guideway "
              f"{doc['critical_delay_min_s'] * 1e3:.4f} ms at least ({doc['critical_delay_min_at']}), "
              f"{doc['guideway_limited_points']} of {len(spec.f1_hz) * len(spec.mass_ratio) * len(spec.zeta)} "
              f"design points below the rigid-track value")
        for m, z, d, f, side in res.f1_crossings:
            print(f"  boundary: mass ratio {m:.4g}, zeta {z:g}, delay {d * 1e3:g} ms: f1 = {f:.4g} Hz "
                  f"(stable {side})")
    with _sigint_deferred():
        if csv_path is not None:
            res.write_csv(csv_path)
            _note(args, f"wrote {csv_path}")
        if folder is not None:
            from .simulation.output import write_figures

            done = write_figures(folder, {"stability_map_abscissa.png": sm.plot_abscissa_map(res),
                                          "stability_map_critical_delay.png": sm.plot_critical_delay(res)})
            _note(args, f"wrote {len(done['files'])} figures to {folder.path}" + _removed_text(done))
    return EXIT_OK
# ---- end stability --map


# --------------------------------------------------------------------------- options
def _add_common(sp: argparse.ArgumentParser, params: bool = True, json_doc: bool = True) -> None:
    if params:
        sp.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter file (TOML); each section it contains replaces the default one. Repeatable.")
        sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one scenario or parameter key, e.g. --set controller.k4=30000 or "
                             "--set scenario.speed_kmh=250 (value is a TOML literal). Repeatable.")
    if json_doc:
        sp.add_argument("--json", action="store_true", help="print only a JSON document on stdout")
    sp.add_argument("--quiet", action="store_true", help="no progress display and no notes on stderr")
    sp.add_argument("--debug", action="store_true", help="on an internal error, show the full traceback")


def _config(args):
    from .config.load import load_config

    return load_config(getattr(args, "scenario", None), args.params, args.set)


def _prepare(cfg, channels=(), stream_to=None):
    from .simulation.prerun import prepare

    return prepare(cfg, channels, stream_to)


# --------------------------------------------------------------------------- stability
def cmd_stability(args) -> int:
    from .analysis import linear
    from .vehicle.model import build_vehicle

    folder = None
    if args.plots:
        from .simulation.output import check_output_dir

        folder = check_output_dir(args.plots)
    if args.map:
        return _stability_map(args, folder)
    if args.on_guideway:
        return _stability_on_guideway(args, folder)
    p = _config(args).params
    model = build_vehicle(p, args.model)
    report = linear.stability_report(model, margins=True, multiloop=not args.no_disk_margin)
    if args.json:
        _emit(args, _dumps(report.to_dict()))
    else:
        print(f"{model.kind} vehicle: {model.n_states} states, "
              f"{'STABLE' if report.stable else 'UNSTABLE'} (spectral abscissa {report.spectral_abscissa:.4f} 1/s)")
        print("\nClosed-loop poles up to 30 Hz (one of each complex pair):")
        print(report.pole_table())
        print("\nLevitation-loop margins:")
        print(report.margin_table())
    if folder is not None:
        from .analysis import plots
        from .simulation.output import write_figures

        figs = {"poles.png": plots.pole_map(report), "margins.png": plots.margin_chart(report),
                "loop_bode.png": plots.loop_bode(model, model.loop_names()[0]),
                "rail_bode.png": plots.rail_bode(model, [f"{model.groups['sensors'][0]}.gap", "cabin.acc_z"])}
        with _sigint_deferred():
            done = write_figures(folder, figs)
        _note(args, f"wrote {len(done['files'])} figures to {folder.path}" + _removed_text(done))
    return EXIT_OK if report.stable else EXIT_INVALID


def _removed_text(done) -> str:
    return f" (removed earlier files: {', '.join(done['removed'])})" if done.get("removed") else ""


# --------------------------------------------------------------------------- simulate
def _print_summary(cfg, sim, res, doc) -> None:
    sc = cfg.scenario
    print(f"{sc.model} vehicle(s): {sc.n_vehicles} at {sc.speed_kmh:g} km/h, {len(res.time)} of "
          f"{-(-sim.n_steps // sc.record_every)} samples, dt {sc.dt_s:g} s "
          f"({res.timing.get('run_s', float('nan')):.2f} s run, {res.timing.get('build_s', float('nan')):.2f} s build)"
          + ("" if res.complete else " - INTERRUPTED: the finished part only"))
    rows = [(k, v) for k, v in doc["summary"].items() if not k.startswith("check_") and v != ""]
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        unit = doc["units"].get(k, "")
        unit = f" {unit}" if unit not in ("", "-") and not isinstance(v, (bool, str)) else ""
        print(f"  {k:<{w}}  {v:.6g}{unit}" if isinstance(v, float) else f"  {k:<{w}}  {v}{unit}")
    _print_not_available({k: why for k, why in doc["not_available"].items() if not k.startswith("check_")})
    _print_checks(res.summary)
    for m in doc["messages"]:
        print(f"note: {m}")


def _print_not_available(why_by_key: dict) -> None:
    """The summaries a run cannot give, once per reason (a linear run has a dozen magnet-limit
    summaries that share one), with their keys (summary.json lists each with its reason)."""
    import textwrap

    by_reason: dict[str, list[str]] = {}
    for k, why in why_by_key.items():
        by_reason.setdefault(why, []).append(k)
    for why, keys in by_reason.items():
        print(f"  n/a ({why}):")
        print(textwrap.fill(", ".join(keys), width=100, initial_indent="    ", subsequent_indent="    "))


def _print_checks(summary) -> None:
    """The design-code checks of a run as a short table (after the summaries)."""
    from .analysis.code_checks import checks_from_summary, format_checks

    checks = checks_from_summary(summary)
    if checks:
        print("design-code checks (limits and sources: summary.json, README 'Real guideways'):")
        print("\n".join("  " + line for line in format_checks(checks).splitlines()))


def _write_check_envelope(args, rows) -> None:
    """``sweep_checks.png``: every design-code check against speed with its limit."""
    from .analysis.code_checks import plot_check_envelope

    ok = [r for r in rows if r.get("status") != "failed"]
    if not any(isinstance(r.get(k), str) for r in ok for k in r if k.startswith("check_") and k.endswith("_name")):
        _note(args, "no check envelope figure (no run has design-code checks)")
        return
    plot_check_envelope(ok, Path(args.out) / "sweep_checks.png")


def cmd_simulate(args) -> int:
    from .simulation.output import check_output_dir, summary_document, write_result

    cfg = _config(args)
    if args.stream and not args.out:
        raise ParameterError("--stream: no --out DIR given; expected --out DIR, the folder the histories are "
                             "streamed to")
    folder = check_output_dir(args.out) if args.out and not args.stream else None
    sim = _prepare(cfg, stream_to=args.out if args.stream else None)  # a streamed folder: checked there
    bar = _Progress(_progress_enabled(args), "simulate")
    try:
        res = sim.run(on_progress=bar.fraction)
    finally:
        bar.close()
    doc = summary_document(res, cfg)
    if not args.json:
        _print_summary(cfg, sim, res, doc)
    rc = EXIT_INTERRUPTED if not res.complete else (EXIT_OK if res.summary.get("physically_valid", True)
                                                    else EXIT_INVALID)
    files, write_error = {}, None
    if res.source is not None:  # streamed: the histories are on disk; summary (with the inputs) and figure
        files, write_error = _write_streamed(args, res, cfg)
    elif folder is not None and len(res.time) == 0:  # interrupted before the first step: nothing finished
        _note(args, f"{folder.path}: interrupted before the first time step; no files written")
    elif folder is not None:
        bar = _Progress(_progress_enabled(args), "writing files")
        with _sigint_deferred() as interrupted:
            try:
                done = write_result(res, folder, csv=not args.no_csv, config=cfg,
                                    on_progress=lambda f, name: bar.fraction(f, name))
                files = done["files"]
                if done["removed"]:
                    _note(args, f"{folder.path}: removed earlier files not rewritten: {', '.join(done['removed'])}")
            except OSError as exc:
                write_error = f"{folder.path}: writing the result files failed ({exc}); the results printed are complete"
            finally:
                bar.close()
        if interrupted:
            rc = EXIT_INTERRUPTED
    if args.json:
        _emit(args, _dumps({**doc, "files": files, "write_error": write_error}))
    elif files:
        for kind, f in files.items():
            _note(args, f"wrote {kind}: {f}")
    if write_error:
        print(f"maglev-ctrl: error: {write_error}", file=sys.stderr)
        return EXIT_INPUT
    return rc


def _write_streamed(args, res, cfg) -> tuple[dict, str | None]:
    """The files a streamed run's folder gets beside its histories (``summary.json`` with the
    input hashes, the figure); ``(files, error)``."""
    from .simulation.output import write_streamed

    bar = _Progress(_progress_enabled(args), "writing files")
    with _sigint_deferred():
        try:
            return write_streamed(res, config=cfg, on_progress=lambda f, name: bar.fraction(f, name))["files"], None
        except OSError as exc:
            return {}, f"{res.source}: writing the summary and figure failed ({exc}); the histories are on disk"
        finally:
            bar.close()


# --------------------------------------------------------------------------- resonance
def cmd_resonance(args) -> int:
    from .analysis import resonance

    resonance.check_options(args.modes, args.i_max, args.max_speed_kmh)
    cfg = _config(args)
    sc, p = cfg.scenario, cfg.params
    rows = resonance.predict(sc, p, modes=range(1, args.modes + 1), i_max=args.i_max,
                             speed_range_kmh=(0.0, args.max_speed_kmh))
    spans = resonance.span_cancellation(sc, p)
    if args.json:
        _emit(args, _dumps({"scenario": {"n_vehicles": sc.n_vehicles, "vehicle_spacing_m": sc.vehicle_spacing_m,
                                   "n_spans": sc.n_spans, "rigid_track": sc.rigid_track},
                      "spans": spans, "resonances": [r.to_dict() for r in rows]}))
    else:
        print(resonance.table(rows) if rows else resonance.no_resonance_reason(sc, args.max_speed_kmh))
        for line in resonance.cancellation_lines(spans):
            print(line)
    return EXIT_OK


# --------------------------------------------------------------------------- sweep
def _dask_client(address: str, timeout_s: float = 5.0):
    try:
        from dask.distributed import Client
    except ImportError:
        raise ParameterError("--scheduler: dask.distributed is not installed; expected `pip install "
                             "\"maglev_ctrl[dask]\"`") from None
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"--scheduler: cannot connect to {address!r} within {timeout_s:g} s ({first[:160]}); "
                             f"expected the address of a running Dask scheduler, e.g. tcp://host:8786") from None


def cmd_sweep(args) -> int:
    from .simulation import sweep

    if args.workers < 1:
        raise ParameterError(f"--workers: value {args.workers!r}; expected at least 1 worker process")
    cfg = _config(args)
    spec = sweep.SweepSpec.from_options(cfg, args.speeds, args.axis, args.channel)
    client = _dask_client(args.scheduler) if args.scheduler else None
    try:
        plan = sweep.prepare_sweep(spec, args.out, resume=args.resume)
    except BaseException:
        if client is not None:
            client.close()
        raise
    if plan.removed:
        _note(args, f"{plan.out}: removed earlier files: {', '.join(plan.removed)}")
    bar = _Progress(_progress_enabled(args), "sweep", total=len(plan.runs), unit="run")
    if bar.bar is not None:
        bar.bar.update(len(plan.runs) - len(plan.todo))
    try:
        rows = sweep.run_sweep(plan, workers=args.workers, client=client, on_row=lambda r: bar.step())
    finally:
        bar.close()
        if client is not None:
            client.close()
    try:  # the figure: maxima against speed with the predicted resonance speeds marked
        from .analysis.signals import write_sweep_figure

        write_sweep_figure(rows, spec, Path(args.out) / "sweep.png")
    except (ValueError, KeyError) as exc:  # an empty or all-failed table has nothing to plot
        _note(args, f"no sweep figure ({exc})")
    _write_check_envelope(args, rows)
    bad = [r for r in rows if r["status"] != "ok"]
    if args.json:
        _emit(args, _dumps({"table": str(plan.table_path), "identity": plan.identity, "rows": rows}))
    else:
        print(f"{len(rows)} runs in {plan.table_path} ({len(bad)} failed or invalid)")
    return EXIT_OK


# --------------------------------------------------------------------------- redesign
def cmd_redesign(args) -> int:
    from .design import options
    from .design import redesign as rd
    from .simulation.output import check_output_file

    if args.out:
        check_output_file(args.out)
    cfg = _config(args)
    p = cfg.params
    gains = options.parse_gains(args.gains)
    if args.place:
        targets = options.parse_place(args.place, gains)
        res = rd.place_loop_poles(targets, p, gains)
        doc = {"route": "pole placement (single loop)", "gains_before": res.gains_before,
               "gains_after": res.gains_after, "targets": [[t.real, t.imag] for t in res.targets],
               "iterations": res.iterations}
        text = "\n".join(f"{k}: {v}" for k, v in doc.items())
    else:
        spec = options.redesign_spec(args.model, args.grade, args.gains, args.speeds, args.objective,
                                     args.constraint, args.factor_bounds, args.plates, args.observer,
                                     args.observer_bounds, args.guideway_positions, args.guideway)
        bar = _Progress(_progress_enabled(args), f"redesign, IPOPT iterations (at most {rd.MAX_ITER} per solve)",
                        total=rd.MAX_ITER, unit="it")
        try:
            res = rd.redesign(spec, p, on_iteration=lambda k, f: bar.step(f"objective {f:.6g}"),
                              scenario=cfg.scenario)
        finally:
            bar.close()
        doc = {"status": res.status, "gains_before": res.gains_before, "gains_after": res.gains_after,
               "objective_before": res.objective_before, "objective_after": res.objective_after,
               "active_constraints": list(res.active_constraints), "active": [a.to_dict() for a in res.active],
               "table": res.table}
        text = _redesign_text(res)
    if not args.json:
        print(text)  # printed before any file is written: a failed write loses nothing
    out, write_error = None, None
    if args.out:
        try:
            with _sigint_deferred():
                out = rd.write_controller_toml(res, p, args.out)
            _note(args, f"wrote {out} (use it with --params)")
        except OSError as exc:
            write_error = f"{args.out}: writing the controller file failed ({exc}); the result printed is complete"
    if args.json:
        _emit(args, _dumps({**doc, "controller_file": str(out) if out else None, "write_error": write_error}))
    if write_error:
        print(f"maglev-ctrl: error: {write_error}", file=sys.stderr)
        return EXIT_INPUT
    return EXIT_OK


def _redesign_text(res) -> str:
    lines = [f"objective {res.objective_before:.4g} -> {res.objective_after:.4g} ({res.status})",
             "active constraints and bounds: " + ("none" if not res.active else "")]
    lines += [f"  {a.name}: value {a.value:.6g}, limit {a.limit:.6g}, multiplier {a.multiplier:.4g} (objective "
              f"-{a.objective_per_unit:.4g} per unit relaxed)" for a in res.active]
    w = max(len(k) for k in res.table)
    lines.append(f"{'':<{w}}  {'before':>12}  {'after':>12}")
    lines += [f"{k:<{w}}  {v['before']:>12.5g}  {v['after']:>12.5g}" for k, v in res.table.items()]
    return "\n".join(lines)


def cmd_verify(args) -> int:
    """Run the verification suite; print its table (or, with --json, the checks as JSON);
    with --out write the report and figures.  Exit 0 when no check fails (pending checks
    are listed, not failures), else 1."""
    from .verification import CASES, run, write_report

    unknown = [c for c in args.case if c not in CASES]
    if unknown:
        raise ParameterError(f"--case: {unknown[0]!r} is not a verification case; expected one of {list(CASES)}")
    table = run(args.case or None)
    if args.json:
        _emit(args, _dumps(table.to_dict()))
    else:
        print(table.summary_table())
        print(f"{len(table.checks) - table.n_failed - table.n_pending} of {len(table.checks)} checks pass, "
              f"{table.n_failed} fail, {table.n_pending} pending")
    if args.out:
        _note(args, f"wrote {write_report(table, args.out)} and its figures")
    return EXIT_OK if table.passed else EXIT_INVALID


# --------------------------------------------------------------------------- parser
def _parser_stability(sub) -> None:
    sp = sub.add_parser("stability", help="poles, mode labels and levitation-loop margins of the vehicle")
    sp.add_argument("--model", choices=["3d", "2d", "single_loop"], default="3d")
    _add_common(sp)
    sp.add_argument("--plots", metavar="DIR", help="write pole map, margin chart and Bode plots (PNG) to DIR")
    sp.add_argument("--no-disk-margin", action="store_true", help="skip the multiloop disk margin (faster)")
    # ---- stability --on-guideway options
    sp.add_argument("--on-guideway", action="store_true",
                    help="the vehicle frozen on the scenario's flexible girder: coupled poles, girder-mode damping, "
                         "margins with the girder in the loop")
    sp.add_argument("--position", type=float, default=None, metavar="X",
                    help="vehicle centre from the start of the first span, m (default: midspan)")
    sp.add_argument("--positions", default=None, metavar="A:B:N",
                    help="scan N positions from A to B (m); write --positions=A:B:N when A is negative")
    sp.add_argument("--speed-kmh", default="0", metavar="V",
                    help="speed of the frozen-time model, km/h (default 0: standstill); a comma list scans speeds")
    # ---- end stability --on-guideway options
    # ---- stability --map options
    sp.add_argument("--map", choices=["full", "coarse"], default=None,
                    help="the stability study over the guideway design space (f1 1-200 Hz, modal mass / vehicle "
                         "mass 0.05-20, damping 0.002-0.05, loop delay 0-5 ms; README 'Where is the stability "
                         "boundary?'): 'full' (12 x 12 x 3 x 9 points) or 'coarse' (5 x 5 x 2 x 4)")
    sp.add_argument("--map-csv", default=None, metavar="FILE", help="with --map: write the table (one row per "
                    "point) to FILE, atomically")
    sp.add_argument("--progress", action="store_true", help="show progress on stderr also when it is not a terminal")
    # ---- end stability --map options
    sp.set_defaults(func=cmd_stability)


def _parser_simulate(sub) -> None:
    sp = sub.add_parser("simulate", help="coupled vehicle-girder time simulation (default: the paper's base case)",
                        description="Coupled time simulation of a scenario. --set takes scenario keys "
                                    "(scenario.speed_kmh=250) and parameter keys (controller.k4=30000) alike. Exit "
                                    "status: 0 done, 1 done but physically invalid (gap contact or gap >= 2 z_o), "
                                    "2 bad input or unusable --out, 3 internal error, 130 interrupted (the finished "
                                    "part is still written).")
    sp.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO.toml",
                    help="scenario file (default: models/base_case.toml, the paper's base case)")
    _add_common(sp)
    sp.add_argument("--out", metavar="DIR", help="write result.npz, result.csv, summary.json and "
                                                 "time_histories.png to DIR (checked before the run)")
    sp.add_argument("--no-csv", action="store_true", help="with --out: skip the CSV file (large for long runs)")
    sp.add_argument("--stream", action="store_true",
                    help="with --out: write the stored histories to DIR as the run advances (one .npy file per "
                         "vehicle and girder group, an index, summary.json, the figure; no result.csv or "
                         "result.npz); memory then holds no histories. Read back with SimulationResult.open(DIR)")
    sp.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal")
    sp.set_defaults(func=cmd_simulate)


def _parser_resonance(sub) -> None:
    sp = sub.add_parser("resonance", help="predicted girder and vehicle resonance speeds (Eqs. 45, 46, 49)")
    sp.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO.toml")
    _add_common(sp)
    sp.add_argument("--modes", type=int, default=3, help="girder modes per family (default 3)")
    sp.add_argument("--i-max", type=int, default=5, help="largest sub-resonance index i of Eq. (46) (default 5)")
    sp.add_argument("--max-speed-kmh", type=float, default=600.0, help="list speeds up to this (default 600)")
    sp.set_defaults(func=cmd_resonance)


def _parser_sweep(sub) -> None:
    sp = sub.add_parser("sweep", help="the coupled simulation over a list of speeds (and other axes), in parallel")
    sp.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO.toml")
    _add_common(sp)
    sp.add_argument("--speeds", required=True, metavar="START:STOP:STEP", help="speeds in km/h, e.g. 20:500:10 "
                                                                               "(stop included) or 100,200,300")
    sp.add_argument("--axis", action="append", default=[], metavar="KEY=V1,V2",
                    help="an extra axis over a scenario or parameter key, e.g. scenario.irregularity.grade=good,poor")
    sp.add_argument("--channel", action="append", default=[], metavar="NAME",
                    help="channel whose absolute maximum goes into the table (default: midspan and quarter-point "
                         "deflection and acceleration). Repeatable.")
    sp.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)), help="local worker processes")
    sp.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster (needs maglev_ctrl[dask])")
    sp.add_argument("--out", required=True, metavar="DIR", help="sweep.csv (one row per run) and sweep.json")
    sp.add_argument("--resume", action="store_true", help="run only the rows missing from DIR/sweep.csv (the same "
                                                          "sweep only: same file contents, --set, axes, channels)")
    sp.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal")
    sp.set_defaults(func=cmd_sweep)


def _parser_redesign(sub) -> None:
    sp = sub.add_parser("redesign", help="optimise the controller gains (IPOPT) for ride, gap and current "
                                         "under margin constraints")
    _add_common(sp)
    sp.add_argument("--model", choices=["3d", "2d"], default="3d")
    sp.add_argument("--gains", default="k1,k2,k4,k5", help="gains to optimise (default k1,k2,k4,k5)")
    sp.add_argument("--speeds", default="300", help="speeds in km/h, e.g. 300 or 100,200,300")
    sp.add_argument("--grade", choices=["good", "normal", "poor"], default="normal")
    sp.add_argument("--plates", choices=["independent", "coherent"], default=None,
                    help="how the two plates' irregularities relate (README 'Irregularity of the two plates'; "
                         "default: the scenarios' default, independent)")
    sp.add_argument("--objective", action="append", default=[], metavar="acc=W,gap=W,current=W",
                    help="weights of the normalised mean squares (default acc=1,gap=1,current=0.2)")
    sp.add_argument("--constraint", action="append", default=[], metavar="NAME=VALUE",
                    help="sigma_min=1/s (default 0.05), ms_max (single-loop sensitivity peak, default 1.6), "
                         "current_rms_max_A and voltage_rms_max_V (RMS budget, mean over the loops; default "
                         "none), guideway_sigma_min=1/s and guideway_zeta_min (the vehicle at standstill on the "
                         "guideway: spectral abscissa <= -sigma, every girder mode's damping >= zeta; default none). "
                         "Every model has the loop delay controller.loop_delay_s (--set) as its Pade filter")
    sp.add_argument("--factor-bounds", metavar="LO,HI", help="each gain within [LO, HI] x its start value "
                                                             "(default 0.25,4)")
    sp.add_argument("--observer", default="", metavar="T1,...,V3",
                    help="observer constants to optimise as well (among T1..T5, V1..V3; default none)")
    sp.add_argument("--observer-bounds", metavar="LO,HI", help="each observer constant within [LO, HI] x its "
                                                               "start value (default 0.5,2)")
    sp.add_argument("--guideway-positions", metavar="A:B:N", default=None,
                    help="vehicle centres (m from the first span's start) where the guideway constraints hold: "
                         "A:B:N or a comma list (default: 5 from the first span's entry to its exit); write "
                         "--guideway-positions=A:B:N when A is negative")
    sp.add_argument("--guideway", action="append", default=[], metavar="SCENARIO.toml",
                    help="a further scenario whose layout the guideway constraints hold on (repeatable; the "
                         "base case, with --set scenario.* keys, is always one unless it has a rigid track)")
    sp.add_argument("--place", action="append", default=[], metavar="F_HZ:DAMPING",
                    help="classical route instead of the optimisation: move the single loop's nearest pole pair "
                         "to this frequency and damping (repeatable)")
    sp.add_argument("--out", metavar="FILE", help="write the redesigned [controller] parameter file")
    sp.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal")
    sp.set_defaults(func=cmd_redesign)


def _parser_verify(sub) -> None:
    sp = sub.add_parser("verify", help="the verification suite: closed forms, textbook loops and benchmarks "
                                       "against the toolbox")
    sp.add_argument("--case", action="append", default=[], metavar="NAME", help="run only this case (repeatable)")
    sp.add_argument("--out", metavar="DIR", help="write DIR/verification.md and DIR/verification/*.png "
                                                 "(the shipped report: --out docs)")
    _add_common(sp, params=False)
    sp.set_defaults(func=cmd_verify)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="maglev-ctrl", description="EMS maglev levitation control and "
                                 "vehicle-guideway interaction (UTM vehicle).",
                                 epilog="Exit status: 0 done, 1 done but physically invalid, 2 bad input, 3 internal "
                                        "error (please report it), 130 interrupted.")
    ap.add_argument("--version", action="version", version=f"maglev_ctrl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    _parser_stability(sub)
    _parser_simulate(sub)
    _parser_resonance(sub)
    _parser_sweep(sub)
    _parser_redesign(sub)
    _parser_verify(sub)
    return ap


@contextlib.contextmanager
def _route_messages(quiet: bool):
    """While a command runs, library warnings and ``maglev_ctrl`` log records go to stderr
    as one line each (``--quiet``: log records of level WARNING and above only); the
    previous state is restored afterwards (``main`` may be called from Python)."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"maglev-ctrl: warning: {message}", file=sys.stderr)

    log = logging.getLogger("maglev_ctrl")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("maglev-ctrl: %(message)s"))
    saved = warnings.showwarning, log.level
    warnings.showwarning = show
    log.addHandler(handler)
    log.setLevel(logging.WARNING if quiet else logging.INFO)
    try:
        yield
    finally:
        warnings.showwarning = saved[0]
        log.setLevel(saved[1])
        log.removeHandler(handler)


def main(argv: list[str] | None = None) -> int:
    """The command line: its exit code (0 done, 1 physically invalid, 2 bad input, 130
    interrupted, 3 internal error).  Called as the program (``argv`` None), SIGINT is
    ignored once the command has returned: its work is done and its files written, and an
    interrupt during the interpreter's shutdown would only replace the exit code by a
    death from the signal."""
    rc = _command(argv)
    if argv is None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return rc


def _command(argv: list[str] | None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    args.stdout = sys.stdout
    try:
        # with --json stdout holds the document only: any other print (e.g. a solver's
        # banner through Python's stdout) goes to stderr
        with _route_messages(args.quiet), contextlib.redirect_stdout(sys.stderr if args.json else sys.stdout):
            return args.func(args)
    except (ParameterError, SimulationError) as exc:
        print(f"maglev-ctrl: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("maglev-ctrl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of stdout went away (e.g. '| head'): not an error of ours
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the program failed, not the input: say so in one line
        if args.debug:
            traceback.print_exc()
        print(f"maglev-ctrl: internal error: {type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}"
              f" - this is a bug, please report it with the command line to {ISSUES_URL}"
              f"{'' if args.debug else ' (run again with --debug for the traceback)'}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())

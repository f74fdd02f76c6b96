"""The ``maglev-ctrl`` command: a thin layer over the Python API.

Errors in the input (parameter files, ``--set``) end the command with exit status 2 and
one line on stderr that names the file, key, value and what was expected.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from .params import ParameterError, load_params


def _jsonable(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def _add_param_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--params", action="append", default=[], metavar="FILE",
                    help="parameter file (TOML); each section it contains replaces the default one. Repeatable.")
    sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override one parameter, e.g. --set controller.k4=30000 (value is a TOML literal). "
                         "Repeatable.")


def _params(args):
    return load_params(args.params, args.set)


def cmd_stability(args) -> int:
    from . import linear
    from .vehicle import build_vehicle

    p = _params(args)
    model = build_vehicle(p, args.model)
    report = linear.stability_report(model, margins=True, multiloop=not args.no_disk_margin)
    if args.json:
        print(json.dumps(_jsonable(report.to_dict()), indent=1))
    else:
        print(f"{model.kind} vehicle: {model.n_states} states, "
              f"{'STABLE' if report.stable else 'UNSTABLE'} (spectral abscissa {report.spectral_abscissa:.4f} 1/s)")
        print("\nClosed-loop poles up to 30 Hz (one of each complex pair):")
        print(report.pole_table())
        print("\nLevitation-loop margins (loop broken at its voltage, the others closed):")
        print(report.margin_table())
    if args.plots:
        from . import plots

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        figs = {
            "poles.png": plots.pole_map(report),
            "margins.png": plots.margin_chart(report),
            "loop_bode.png": plots.loop_bode(model, model.loop_names()[0]),
            "rail_bode.png": plots.rail_bode(model, [f"{model.groups['sensors'][0]}.gap", "cabin.acc_z"]),
        }
        for name, fig in figs.items():
            fig.savefig(out / name, dpi=110)
        print(f"wrote {len(figs)} figures to {out}", file=sys.stderr)
    return 0 if report.stable else 1


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="maglev-ctrl", description="EMS maglev levitation control and "
                                 "vehicle-guideway interaction (UTM vehicle).")
    ap.add_argument("--version", action="version", version=f"maglev_ctrl {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    sp = sub.add_parser("stability", help="poles, mode labels and levitation-loop margins of the vehicle")
    sp.add_argument("--model", choices=["3d", "2d", "single_loop"], default="3d")
    _add_param_options(sp)
    sp.add_argument("--json", action="store_true", help="print only a JSON document on stdout")
    sp.add_argument("--plots", metavar="DIR", help="write pole map, margin chart and Bode plots (PNG) to DIR")
    sp.add_argument("--no-disk-margin", action="store_true", help="skip the multiloop disk margin (faster)")
    sp.set_defaults(func=cmd_stability)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as exc:
        print(f"maglev-ctrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("maglev-ctrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

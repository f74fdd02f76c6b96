"""Scenarios of the coupled time simulation: what runs over what, how fast, for how long.

A scenario file is TOML with one ``[scenario]`` table (plain keys whose names carry their
unit, e.g. ``speed_kmh``, ``dt_s``), its ``[scenario.layout]``, ``[scenario.irregularity]``
and ``[scenario.output]`` sub-tables.  Vehicle, controller, girder and spectrum parameters
are *not* scenario keys: they come from the parameter files (``--params``/``--set``).
Loading is strict: unknown keys, wrong types and impossible values raise
:class:`~maglev_ctrl.params.ParameterError` naming the file, the key, the value and what was
expected.  The built-in default (``models/base_case.toml``) is the paper's base case
(Sec. 5.1): 3D, one vehicle, one 25 m span within 300 m of track, 300 km/h, normal
irregularity, dt = 0.5 ms.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .params import ParameterError, models_dir, parse_set_option, read_toml_file

__all__ = ["Scenario", "load_scenario", "apply_overrides", "default_scenario", "SCENARIO_KEYS", "scenario_markdown",
           "UNIT_TYPES", "DEFAULT_MASS_TOL"]

# key: (type, check, doc)
SCENARIO_KEYS: dict[str, tuple[str, str, str]] = {
    "model": ("str:3d|2d|moving_forces|sprung_mass", "", "vehicle kind: '3d' (146 states per vehicle) or '2d' (68) "
              "UTM car; 'moving_forces' (constant loads) or 'sprung_mass' (masses on spring-dampers), parameters "
              "in the section vehicle_kinds"),
    "speed_kmh": ("float", "nonnegative", "constant running speed V in km/h; 0: a parked run (park_position_m, "
                  "duration_s)"),
    "n_vehicles": ("int", "positive", "number of vehicles in the train (Sec. 4.1, Eq. 41)"),
    "vehicle_spacing_m": ("float", "positive", "distance d_v between the centres of consecutive vehicles, m"),
    "dt_s": ("float", "positive", "time step of the fixed-step integrator (RK4), s"),
    "integrator": ("str:rk4|cvodes", "", "'rk4': compiled fixed-step path (default); 'cvodes': adaptive "
                   "reference path (CVODES, smooth spline inputs; a few times slower)"),
    "cvodes_rtol": ("float", "positive", "relative tolerance of the CVODES reference path (absolute: 1e-4 times "
                    "it); 1e-6 and 1e-8 agree to 1e-5 of every peak on the base case"),
    "extra_time_s": ("float", "nonnegative", "time simulated after the first vehicle's first sensor reaches the "
                     "end of the layout (the train's own length is added automatically)"),
    # ---- magnet model of the time simulation
    "magnet_model": ("str:linear|nonlinear", "", "magnet law of the simulated UTM vehicle: 'linear' (Eqs. 23-24, "
                     "the paper's) or 'nonlinear' (Eqs. 18-19 with the vehicle.limits: chopper voltage, current, "
                     "rail and skid contacts; README 'The nonlinear magnet')"),
    # ---- end magnet model
    # ---- parked runs (speed_kmh = 0)
    "park_position_m": ("float", "any", "with speed_kmh = 0: the vehicle centre from the start of the first span, m "
                        "(12.5: centred on a 25 m span); further vehicles stand vehicle_spacing_m behind"),
    "duration_s": ("float", "nonnegative", "with speed_kmh = 0: the simulated time, s (> 0 required)"),
    "initial_mode": ("str", "", "with speed_kmh = 0: the girder mode that starts with a modal velocity, e.g. "
                     "'span1.vertical1'; '' for none (the run starts from the static equilibrium)"),
    "initial_mode_velocity": ("float", "any", "that mode's initial velocity, m*sqrt(kg)/s (mass-normalised modes)"),
    "initial_gap_loop": ("str", "", "with speed_kmh = 0: the loop whose sensor gap starts displaced, e.g. "
                         "'bogie1.loop1' (vehicle 1) or 'vehicle2.bogie1.loop1'; '' for none"),
    "initial_gap_offset_m": ("float", "any", "that loop's initial sensor-gap offset, m (+ opens the gap; the bogie "
                             "is moved rigidly so that its other gaps change least, README 'Stability on the "
                             "guideway'); |offset| < the nominal gap"),
    # ---- end parked runs
    "layout.run_in_m": ("float", "nonnegative", "rigid ground before the first span, m"),
    "layout.n_spans": ("int", "any", "number of consecutive simply supported spans (>= 1)"),
    "layout.run_out_m": ("float", "nonnegative", "rigid ground after the last span, m"),
    "layout.rigid_track": ("bool", "", "true: no girder at all, the whole track is rigid ground"),
    "layout.span_overrides": ("list", "", "optional list (one table per span) of guideway.* keys that differ on "
                              "that span, e.g. [{span_length = 30.26}]"),
    "layout.units": ("list", "", "optional list of the flexible guideway units in order along x, one table each, "
                     "replacing n_spans/span_overrides when given: {type = 'simple', <guideway keys>} (the analytic "
                     "span), {type = 'continuous', spans = [25.0, 30.0, 25.0], bearings = {k_vertical = ...}, piers "
                     "= {mass = ..., k_vertical = ...}, elements_per_span = 40, n_modes = {vertical = 20}, "
                     "<guideway keys>} (beam FE model), {type = 'mode_file', path = 'modes.csv', mass_tol = 1e-3, "
                     "spans = [25.0, 25.0]} (spans: the unit's spans between bearing lines, for the code checks; "
                     "README 'Real guideways')"),
    "irregularity.grade": ("str:none|good|normal|poor", "", "irregularity grade (Sec. 3.2); 'none' for a smooth "
                           "track"),
    "irregularity.seed": ("int", "nonnegative", "random seed of the phases of Eq. (34b)"),
    "irregularity.profile_file": ("str", "", "optional measured/saved profile (CSV or NPZ) used instead of "
                                  "synthesis; '' for none"),
    "irregularity.plates": ("str:independent|coherent", "", "how the two plates' profiles relate: 'independent' "
                            "(Sec. 3.2, four independent realisations; the paper's scenarios) or 'coherent' (mean "
                            "profile and alignment plus cross-level and gauge from their own spectra, README "
                            "'Irregularity of the two plates'); not used with a profile_file"),
    "irregularity.taper_m": ("float", "nonnegative", "length over which the profile is faded in from x = "
                             "start of the vehicle, so the levitated static state is a consistent initial "
                             "condition"),
    # ---- rail step (a girder joint offset, maglev_ctrl.guideway.rail_step)
    "rail_step.position_m": ("float", "nonnegative", "rail step: x of the joint (the middle of its ramp) from the "
                             "start of the track, m (200: the base case's first support)"),
    "rail_step.height_m": ("float", "any", "rail step: vertical offset of the rail after the joint, m, z down "
                           "(> 0: the rail comes closer to the magnets, the gap closes); 0 for none"),
    "rail_step.ramp_length_m": ("float", "positive", "rail step: length of the C2 (quintic) ramp that stands for "
                                "the step, m; its crossing should take >= 20 time steps (dt_s)"),
    # ---- end rail step
    "output.vehicle_channels": ("list", "", "vehicle output groups recorded for every vehicle: any of 'gaps', "
                                "'currents', 'forces', 'lateral_forces', 'cabin', 'strokes', or exact output "
                                "names such as 'bogie1.sensor1.gap'"),
    "output.girder_points": ("list", "", "points of every span where girder responses are recorded, as "
                             "fractions of the span length"),
    "output.record_every": ("int", "positive", "keep every n-th time step in the histories (the extremes "
                            "behind the summaries use every step; the comfort indices and the filtered "
                            "design-code checks use the kept steps)"),
}

_SECTIONS = ("layout", "irregularity", "rail_step", "output")
VEHICLE_GROUPS = ("gaps", "currents", "forces", "lateral_forces", "cabin", "strokes", "voltages")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (SI inside; ``speed`` in m/s)."""

    model: str = "3d"
    speed_kmh: float = 300.0
    n_vehicles: int = 1
    vehicle_spacing_m: float = 12.1
    dt_s: float = 0.0005
    integrator: str = "rk4"
    cvodes_rtol: float = 1e-6
    extra_time_s: float = 0.0
    magnet_model: str = "linear"
    park_position_m: float = 12.5
    duration_s: float = 0.0
    initial_mode: str = ""
    initial_mode_velocity: float = 0.0
    initial_gap_loop: str = ""
    initial_gap_offset_m: float = 0.0
    run_in_m: float = 200.0
    n_spans: int = 1
    run_out_m: float = 75.0
    rigid_track: bool = False
    span_overrides: tuple = ()
    units: tuple = ()
    grade: str = "normal"
    seed: int = 1
    profile_file: str = ""
    plates: str = "independent"
    taper_m: float = 20.0
    rail_step_position_m: float = 200.0
    rail_step_height_m: float = 0.0
    rail_step_ramp_length_m: float = 0.2
    vehicle_channels: tuple = ("gaps", "currents", "forces", "cabin")
    girder_points: tuple = (0.25, 0.5)
    record_every: int = 1
    source: str = "built-in"

    @property
    def speed(self) -> float:
        """Speed in m/s."""
        return self.speed_kmh / 3.6

    def replace(self, **changes) -> "Scenario":
        """A new scenario with some fields changed (validated again)."""
        return _validated(dataclasses.replace(self, **changes), self.source)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d


_FIELD_OF = {k: k.split(".")[-1] for k in SCENARIO_KEYS}
_FIELD_OF.update({k: k.replace(".", "_") for k in SCENARIO_KEYS if k.startswith("rail_step.")})


def _bad(where: str, key: str, value: Any, expected: str) -> ParameterError:
    return ParameterError(f"{where}: key 'scenario.{key}': value {value!r}; expected {expected}")


def _check(key: str, value: Any, where: str) -> Any:
    kind, check, _ = SCENARIO_KEYS[key]
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise _bad(where, key, value, "a finite real number")
        value = float(value)
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _bad(where, key, value, "an integer")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise _bad(where, key, value, "true or false")
    elif kind.startswith("str"):
        if not isinstance(value, str):
            raise _bad(where, key, value, "a string")
        if ":" in kind:
            choices = kind.split(":", 1)[1].split("|")
            if value not in choices:
                raise _bad(where, key, value, "one of " + ", ".join(repr(c) for c in choices))
    elif kind == "list":
        if not isinstance(value, (list, tuple)):
            raise _bad(where, key, value, "a list")
        value = tuple(value)
    if check == "positive" and not value > 0:
        raise _bad(where, key, value, "a value > 0")
    if check == "nonnegative" and not value >= 0:
        raise _bad(where, key, value, "a value >= 0")
    return value


def _validated(sc: Scenario, where: str) -> Scenario:
    """Cross-field checks that need no model (the model-dependent ones run before a simulation)."""
    if not sc.rigid_track and sc.n_spans < 1:
        raise _bad(where, "layout.n_spans", sc.n_spans, "at least 1 span (set layout.rigid_track = true for a "
                                                        "track without girders)")
    if sc.speed_kmh == 0 and not sc.duration_s > 0:  # ---- parked run
        raise _bad(where, "duration_s", sc.duration_s, "a duration > 0 s for a parked run (speed_kmh = 0)")
    if sc.speed_kmh > 0 and (sc.initial_mode or sc.initial_mode_velocity):
        raise _bad(where, "initial_mode", sc.initial_mode, "'' and initial_mode_velocity = 0 for a moving run "
                   "(an initial girder mode velocity is for parked runs, speed_kmh = 0)")
    if sc.speed_kmh > 0 and (sc.initial_gap_loop or sc.initial_gap_offset_m):
        key = "initial_gap_loop" if sc.initial_gap_loop else "initial_gap_offset_m"
        raise _bad(where, key, getattr(sc, key), "'' and initial_gap_offset_m = 0 for a moving run (an initial "
                   "gap offset is for parked runs, speed_kmh = 0)")
    if sc.initial_gap_offset_m and not sc.initial_gap_loop:
        raise _bad(where, "initial_gap_loop", sc.initial_gap_loop, "a loop name such as 'bogie1.loop1' with "
                   f"initial_gap_offset_m = {sc.initial_gap_offset_m!r}")
    if sc.span_overrides and len(sc.span_overrides) != sc.n_spans:
        raise _bad(where, "layout.span_overrides", list(sc.span_overrides),
                   f"one table per span ({sc.n_spans} spans)")
    from .params import SCHEMA

    for i, ov in enumerate(sc.span_overrides):
        if not isinstance(ov, Mapping):
            raise _bad(where, "layout.span_overrides", ov, f"a table of guideway keys (span {i + 1})")
        for k in ov:
            if f"guideway.{k}" not in SCHEMA:
                raise _bad(where, "layout.span_overrides", {k: ov[k]},
                           f"guideway keys only (span {i + 1}; e.g. span_length, elastic_modulus)")
    if sc.units:
        if sc.span_overrides:
            raise _bad(where, "layout.span_overrides", list(sc.span_overrides), "no span_overrides together with "
                       "layout.units (give the guideway keys in each unit's table)")
        sc = dataclasses.replace(sc, units=tuple(_check_unit(u, i, where) for i, u in enumerate(sc.units)))
    for f in sc.girder_points:
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f < 1:
            raise _bad(where, "output.girder_points", list(sc.girder_points), "fractions strictly between 0 and 1")
    for ch in sc.vehicle_channels:
        if not isinstance(ch, str):
            raise _bad(where, "output.vehicle_channels", list(sc.vehicle_channels), "a list of strings")
    return sc


# ---------------------------------------------------------------------------- layout.units
UNIT_TYPES = ("simple", "continuous", "mode_file")
_UNIT_KEYS = {"simple": {"type", "name"},
              "continuous": {"type", "name", "spans", "bearings", "piers", "elements_per_span", "n_modes"},
              "mode_file": {"type", "name", "path", "mass_tol", "spans"}}
_SUPPORT_KEYS = {"bearings": ("k_vertical", "k_lateral"), "piers": ("mass", "k_vertical", "k_lateral")}
DEFAULT_MASS_TOL = 1e-3  # relative modal-mass tolerance of a mode file named in a scenario


def _unit_bad(where: str, i: int, key: str, value: Any, expected: str) -> ParameterError:
    return _bad(where, f"layout.units[{i + 1}].{key}", value, expected)


def _positive(v: Any, allow_inf: bool = False) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and v > 0 and (allow_inf or math.isfinite(v))


def _check_supports(u: Mapping[str, Any], i: int, where: str, n_lines: int) -> None:
    for key, fields in _SUPPORT_KEYS.items():
        if key not in u:
            continue
        tables = u[key] if isinstance(u[key], (list, tuple)) else [u[key]]
        if isinstance(u[key], (list, tuple)) and len(tables) != n_lines:
            raise _unit_bad(where, i, key, u[key], f"one table per bearing line ({n_lines}) or one table for all")
        for tab in tables:
            if not isinstance(tab, Mapping) or set(tab) - set(fields):
                raise _unit_bad(where, i, key, tab, f"a table of {', '.join(fields)}")
            for f, v in tab.items():
                ok = (not isinstance(v, bool) and isinstance(v, (int, float)) and 0 <= v < math.inf) if f == "mass" \
                    else _positive(v, allow_inf=True)
                if not ok:
                    raise _unit_bad(where, i, f"{key}.{f}", v, "a mass >= 0 in kg" if f == "mass" else
                                    "a stiffness > 0 in N/m (inf: rigid)")


def _check_unit(u: Any, i: int, where: str) -> Mapping[str, Any]:
    """One ``layout.units`` table checked (keys, types, values); a mode file's path is made
    absolute (relative to the scenario file) and must exist."""
    from .params import SCHEMA

    if not isinstance(u, Mapping) or u.get("type") not in UNIT_TYPES:
        raise _unit_bad(where, i, "type", u.get("type") if isinstance(u, Mapping) else u,
                        "a table with type = one of " + ", ".join(repr(t) for t in UNIT_TYPES))
    kind, u = u["type"], dict(u)
    for k in set(u) - _UNIT_KEYS[kind]:
        if kind == "mode_file" or f"guideway.{k}" not in SCHEMA:
            raise _unit_bad(where, i, k, u[k], f"a key of a {kind!r} unit: {', '.join(sorted(_UNIT_KEYS[kind]))}"
                            + ("" if kind == "mode_file" else " or a guideway key (e.g. elastic_modulus)"))
    if "name" in u and not isinstance(u["name"], str):
        raise _unit_bad(where, i, "name", u["name"], "a string")
    if kind == "continuous" or "spans" in u:
        spans = u.get("spans")
        if not isinstance(spans, (list, tuple)) or not spans or not all(_positive(s) for s in spans):
            raise _unit_bad(where, i, "spans", spans, "a list of one or more span lengths > 0 in m")
        u["spans"] = tuple(float(s) for s in spans)
    if kind == "continuous":
        _check_supports(u, i, where, len(spans) + 1)
        ne = u.get("elements_per_span", 2)
        if isinstance(ne, bool) or not isinstance(ne, int) or ne < 2:
            raise _unit_bad(where, i, "elements_per_span", ne, "an integer >= 2")
        nm = u.get("n_modes", {})
        if not isinstance(nm, Mapping) or any(f not in ("vertical", "lateral", "torsion") or isinstance(n, bool)
                                              or not isinstance(n, int) or n < 0 for f, n in nm.items()):
            raise _unit_bad(where, i, "n_modes", nm, "a table of vertical/lateral/torsion mode counts (integers >= 0)")
    if kind == "mode_file":
        path = u.get("path")
        if not isinstance(path, str) or not path:
            raise _unit_bad(where, i, "path", path, "the path of a mode file (.csv or .npz)")
        p = Path(path)
        if not p.is_absolute() and Path(where).is_file():
            p = Path(where).parent / p
        if not p.is_file():
            raise _unit_bad(where, i, "path", path, f"an existing mode file (looked for {p})")
        u["path"] = str(p.resolve())
        tol = u.get("mass_tol", DEFAULT_MASS_TOL)
        if not _positive(tol):
            raise _unit_bad(where, i, "mass_tol", tol, "a relative tolerance > 0")
    return u


def _from_tree(tree: Mapping[str, Any], where: str, base: Scenario | None = None) -> Scenario:
    if set(tree) - {"scenario"}:
        raise ParameterError(f"{where}: unknown table(s) {sorted(set(tree) - {'scenario'})}; expected only "
                             f"[scenario] and its sub-tables")
    sc = tree.get("scenario", {})
    flat: dict[str, Any] = {}
    for k, v in sc.items():
        if k in _SECTIONS:
            if not isinstance(v, dict):
                raise _bad(where, k, v, f"a table [scenario.{k}]")
            for kk, vv in v.items():
                flat[f"{k}.{kk}"] = vv
        else:
            flat[k] = v
    return _apply(flat, where, base or Scenario())


def _apply(flat: Mapping[str, Any], where: str, base: Scenario) -> Scenario:
    changes = {}
    for k, v in flat.items():
        if k not in SCENARIO_KEYS:
            raise ParameterError(f"{where}: unknown key 'scenario.{k}' (value {v!r}); expected one of the scenario "
                                 f"keys documented in README 'Scenarios'")
        changes[_FIELD_OF[k]] = _check(k, v, where)
    return _validated(dataclasses.replace(base, source=where, **changes), where)


@functools.lru_cache(maxsize=1)
def _base_scenario() -> Scenario:
    """The packaged base case, read once per process (Scenario is immutable)."""
    base_path = models_dir() / "base_case.toml"
    tree, _ = read_toml_file(base_path, "the packaged base case")
    return _from_tree(tree, str(base_path))


def load_scenario(path: str | Path | None = None, overrides: Mapping[str, Any] | list[str] = ()) -> Scenario:
    """Read a scenario file (or the built-in base case) and apply ``scenario.*`` overrides
    (a mapping, or ``"scenario.key=value"`` strings as given to ``--set``)."""
    sc = _base_scenario()
    if path is not None:
        tree, _ = read_toml_file(path, "a scenario TOML file like models/base_case.toml")
        sc = _from_tree(tree, str(path), sc)
    if overrides:
        if not isinstance(overrides, Mapping):
            overrides = dict(parse_set_option(s) for s in overrides)
        sc = apply_overrides(sc, overrides)
    return sc


def apply_overrides(sc: Scenario, overrides: Mapping[str, Any], where: str = "--set") -> Scenario:
    """``sc`` with typed ``scenario.<key>`` overrides applied and validated as in a file."""
    flat = {}
    for k, v in overrides.items():
        if not k.startswith("scenario."):
            raise ParameterError(f"{where}: key {k!r} is not a scenario key; expected 'scenario.<key>'")
        flat[k[len("scenario."):]] = v
    return _apply(flat, where, sc)


def default_scenario() -> Scenario:
    return load_scenario()


def _toml_literal(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_literal(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_literal(x)}" for k, x in v.items()) + "}"
    return repr(v)


def scenario_markdown() -> str:
    """The README's scenario table (defaults written as TOML literals)."""
    sc = default_scenario()
    rows = ["| key | default | meaning |", "|---|---|---|"]
    for k, (_kind, _c, doc) in SCENARIO_KEYS.items():
        v = _toml_literal(getattr(sc, _FIELD_OF[k]))
        rows.append(f"| `scenario.{k}` | `{v}` | {doc.replace('|', '/')} |")
    return "\n".join(rows)

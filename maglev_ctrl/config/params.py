"""Parameters: schema, strict loading from TOML files under ``models/``, overrides.

Every parameter is a leaf ``key = { value = ..., unit = "...", source = "..." }`` in a
TOML file.  The schema below is the single list of keys the toolbox knows; loading
checks each file against it and raises :class:`ParameterError` naming the file, the
key, the offending value and what was expected.  Nothing is clipped or defaulted.

A parameter set is made of *sections* (``vehicle``, ``controller``, ``guideway``,
``irregularity``).  The built-in default (the paper's base case) reads one file per
section from the packaged ``models/`` directory.  A user file passed with ``--params``
may contain any of the sections; each section it contains must be complete and
replaces the default one.  Single values are changed with ``--set key=value``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import tomllib
from dataclasses import dataclass
from types import MappingProxyType
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

__all__ = [
    "ParameterError",
    "Spec",
    "SCHEMA",
    "SECTION_FILES",
    "Params",
    "load_params",
    "default_params",
    "parse_set_option",
    "read_toml_file",
    "schema_markdown",
]


class ParameterError(ValueError):
    """Invalid parameter input.  The message names file, key, value and expectation."""


@dataclass(frozen=True)
class Spec:
    """What one parameter key must hold."""

    unit: str
    kind: str = "float"  # float | int | str | bool
    length: int | str | None = None  # None: scalar; int: fixed length; str: length given by another key
    check: str = "any"  # any | positive | nonnegative | fraction | nonzero
    choices: tuple[str, ...] | None = None
    doc: str = ""
    inf_ok: bool = False  # float: +inf allowed (a limit that is absent)

    def expectation(self) -> str:
        base = {"float": "a real number", "int": "an integer", "str": "a string", "bool": "true or false"}[self.kind]
        if self.length is not None:
            base = f"a list of {self.length} items, each {base}"
        extra = {
            "any": "",
            "positive": " > 0",
            "nonnegative": " >= 0",
            "fraction": " in [0, 1)",
            "nonzero": " != 0",
        }[self.check]
        if self.inf_ok:
            extra += " (inf: no limit)"
        if self.choices:
            extra += " one of " + ", ".join(repr(c) for c in self.choices)
        return base + extra + (f" in {self.unit}" if self.unit not in ("-", "") else "")


S = Spec
SCHEMA: dict[str, Spec] = {
    # ---------------------------------------------------------------- vehicle
    "vehicle.n_bogies": S("-", "int", check="positive", doc="number of bogies j"),
    "vehicle.magnets_per_bogie": S("-", "int", check="positive", doc="electromagnets k per bogie"),
    "vehicle.sensors_per_bogie": S("-", "int", check="positive", doc="gap/acceleration sensors s per bogie (one control loop each)"),
    "vehicle.springs_per_bogie": S("-", "int", check="positive", doc="secondary suspensions i per bogie"),
    "vehicle.length": S("m", check="positive", doc="overall vehicle length (for train spacing checks)"),
    "vehicle.gravity": S("m/s^2", check="positive", doc="gravitational acceleration g"),
    "vehicle.cabin.mass": S("kg", check="positive", doc="cabin mass m_c"),
    "vehicle.cabin.inertia": S("kg*m^2", length=3, check="positive", doc="cabin I_cx, I_cy, I_cz"),
    "vehicle.cabin.height": S("m", doc="H_c, cabin roll lever of the lateral secondary force (Eqs. 7, 10)"),
    "vehicle.bogie.mass": S("kg", check="positive", doc="bogie mass m_b"),
    "vehicle.bogie.inertia": S("kg*m^2", length=3, check="positive", doc="bogie I_bx, I_by, I_bz"),
    "vehicle.bogie.height": S("m", doc="H_b, bogie roll lever of lateral forces (Eqs. 10, 13, 26)"),
    "vehicle.bogie.x": S("m", length="vehicle.n_bogies", doc="a_jx, bogie centre positions along the cabin"),
    "vehicle.magnet.x": S("m", length="vehicle.magnets_per_bogie", doc="e_kx, magnet positions on the bogie"),
    "vehicle.magnet.y": S("m", length="vehicle.magnets_per_bogie", doc="e_ky, magnet lateral positions on the bogie"),
    "vehicle.magnet.loop": S("-", "int", length="vehicle.magnets_per_bogie", check="positive",
                             doc="control loop (sensor number s) that drives magnet k"),
    "vehicle.sensor.x": S("m", length="vehicle.sensors_per_bogie", doc="s_sx, sensor positions on the bogie"),
    "vehicle.sensor.y": S("m", length="vehicle.sensors_per_bogie", doc="s_sy, sensor lateral positions on the bogie"),
    "vehicle.spring.x": S("m", length="vehicle.springs_per_bogie", doc="b_ix, secondary suspension positions on the bogie"),
    "vehicle.spring.y": S("m", length="vehicle.springs_per_bogie", doc="b_iy, secondary suspension lateral positions"),
    "vehicle.suspension.k_vertical": S("N/m", check="positive", doc="secondary vertical spring (k_z of Table 2)"),
    "vehicle.suspension.k_lateral": S("N/m", check="positive", doc="secondary lateral spring (k_y of Table 2)"),
    "vehicle.suspension.c_vertical": S("N*s/m", check="nonnegative", doc="secondary vertical damper c_z"),
    "vehicle.suspension.c_lateral": S("N*s/m", check="nonnegative", doc="secondary lateral damper c_y"),
    "vehicle.magnet.mu0": S("H/m", check="positive", doc="permeability of vacuum mu_o"),
    "vehicle.magnet.turns": S("-", check="positive", doc="coil turns N_m"),
    "vehicle.magnet.pole_area": S("m^2", check="positive", doc="effective pole area A_m"),
    "vehicle.magnet.resistance": S("ohm", check="positive", doc="coil resistance R_m"),
    "vehicle.magnet.nominal_gap": S("m", check="positive", doc="nominal air gap z_o"),
    "vehicle.magnet.pole_width": S("m", check="positive", doc="pole width w_m in K_ey = 2 F_o / (pi w_m), Eq. 26"),
    "vehicle.magnet.guidance_sign": S("-", "str", choices=("restoring", "paper"),
                                      doc="'restoring': guidance force -K_ey*dy on the magnet (erratum 2); "
                                          "'paper': the printed sign of Eq. 15 (unstable, for documentation)"),
    "vehicle.limits.voltage_max": S("V", check="positive", inf_ok=True,
                                    doc="chopper voltage limit: |coil voltage| <= V_max (nonlinear magnet)"),
    "vehicle.limits.current_max": S("A", check="positive", inf_ok=True,
                                    doc="coil current limit i_max: the current does not rise past it (nonlinear magnet)"),
    "vehicle.limits.unidirectional_current": S("-", "bool", doc="nonlinear magnet: the coil current does not fall "
                                               "below 0 (two-quadrant chopper); false: no floor"),
    "vehicle.limits.contact": S("-", "bool", doc="nonlinear magnet: magnet-rail and skid contacts as unilateral "
                                "spring-dampers (false: none)"),
    "vehicle.limits.rail_contact_stiffness": S("N/m", check="nonnegative", doc="magnet-rail contact stiffness "
                                               "(gap < 0), per magnet"),
    "vehicle.limits.rail_contact_damping": S("N*s/m", check="nonnegative", doc="magnet-rail contact damping, per magnet"),
    "vehicle.limits.skid_gap": S("m", check="positive", doc="gap at which the bogie's skid touches the landing "
                                 "surface (mechanical maximum gap)"),
    "vehicle.limits.skid_stiffness": S("N/m", check="nonnegative", doc="skid contact stiffness (gap > skid_gap), "
                                       "per magnet"),
    "vehicle.limits.skid_damping": S("N*s/m", check="nonnegative", doc="skid contact damping, per magnet"),
    "vehicle.limits.field_gap_floor": S("m", check="positive", doc="with contact: smallest gap at which Eqs. 18-19 "
                                        "are evaluated (Eq. 18 is singular at zero gap)"),
    "vehicle.cabin_points.x": S("m", length="vehicle.cabin_points.count",
                                doc="x of extra cabin points whose accelerations are outputs"),
    "vehicle.cabin_points.y": S("m", length="vehicle.cabin_points.count", doc="y of those points"),
    "vehicle.cabin_points.count": S("-", "int", check="nonnegative", doc="number of extra cabin points"),
    # ------------------------------------------------------------- controller
    "controller.k1": S("V*s^2/m", doc="UTM gain k1 (Table 3)"),
    "controller.k2": S("V/m", doc="UTM gain k2 (Table 3)"),
    "controller.k3": S("V/m", doc="UTM gain k3 (Table 3)"),
    "controller.k4": S("V/m", doc="UTM gain k4 (Table 3)"),
    "controller.k5": S("V/m", doc="UTM gain k5 (Table 3)"),
    "controller.T1": S("s", check="positive", doc="observer constant T1 (Table 3)"),
    "controller.T2": S("s", check="positive", doc="observer constant T2 (Table 3)"),
    "controller.T3": S("s", check="positive", doc="observer constant T3 (Table 3)"),
    "controller.T4": S("s", check="positive", doc="observer constant T4 (Table 3)"),
    "controller.T5": S("s", check="positive", doc="observer constant T5 (Table 3)"),
    "controller.V1": S("-", doc="observer constant V1 (Table 3)"),
    "controller.V2": S("-", doc="observer constant V2 (Table 3)"),
    "controller.V3": S("-", doc="observer constant V3 (Table 3)"),
    # ---- loop delay (linear analyses: Pade approximation)
    "controller.loop_delay_s": S("s", check="nonnegative", doc="pure delay of each levitation loop, sensor to "
                                 "applied voltage (filtering, chopper); Pade-approximated in the linear analyses"),
    "controller.loop_delay_pade_order": S("-", "int", check="positive", doc="order of the Pade approximation of "
                                          "the loop delay in the linear analyses"),
    # ---- end loop delay
    "controller.acceleration_signal": S("-", "str", choices=("gap", "absolute"),
                                        doc="'gap': accelerometer reads the second derivative of the sensor gap "
                                            "(Eq. 28 as printed); 'absolute': it reads the bogie's absolute "
                                            "acceleration at the sensor"),
    # --------------------------------------------------------------- guideway
    "guideway.span_length": S("m", check="positive", doc="span length L_b"),
    "guideway.elastic_modulus": S("N/m^2", check="positive", doc="E"),
    "guideway.shear_modulus": S("N/m^2", check="positive", doc="G"),
    "guideway.area": S("m^2", check="positive", doc="cross-sectional area A"),
    "guideway.I_y": S("m^4", check="positive", doc="area moment for vertical bending"),
    "guideway.I_z": S("m^4", check="positive", doc="area moment for lateral bending"),
    "guideway.I_p": S("m^4", check="positive", doc="polar moment of inertia (mass inertia of torsion rho*I_p)"),
    "guideway.J": S("m^4", check="positive", doc="torsional constant"),
    "guideway.density": S("kg/m^3", check="positive", doc="girder density rho_g"),
    "guideway.damping_vertical": S("-", check="fraction", doc="modal damping ratio, vertical modes"),
    "guideway.damping_lateral": S("-", check="fraction", doc="modal damping ratio, lateral modes"),
    "guideway.damping_torsion": S("-", check="fraction", doc="modal damping ratio, torsional modes"),
    "guideway.n_modes_vertical": S("-", "int", check="positive", doc="number of vertical modes"),
    "guideway.n_modes_lateral": S("-", "int", check="nonnegative", doc="number of lateral modes"),
    "guideway.n_modes_torsion": S("-", "int", check="nonnegative", doc="number of torsional modes"),
    "guideway.H_g": S("m", doc="height from girder centroid to reaction plate (Eq. 29)"),
    "guideway.torsion_coupling": S("-", "str", choices=("consistent", "paper"),
                                   doc="'consistent': rail moves by w + e_y*theta and v - H_g*theta (notes item 5); "
                                       "'paper': torsion loaded but not fed back into the gap (Eq. 32a)"),
    # ----------------------------------------------------------- irregularity
    "irregularity.vertical.A": S("m", check="nonnegative", doc="A of Eq. 34a, vertical profile, grade 3 (Table 5)"),
    "irregularity.vertical.Omega1": S("1/m", check="positive", doc="Omega_1, vertical (Table 5)"),
    "irregularity.vertical.Omega2": S("1/m", check="positive", doc="Omega_2, vertical (Table 5)"),
    "irregularity.lateral.A": S("m", check="nonnegative", doc="A of Eq. 34a, lateral profile, grade 3 (Table 5)"),
    "irregularity.lateral.Omega1": S("1/m", check="positive", doc="Omega_1, lateral (Table 5)"),
    "irregularity.lateral.Omega2": S("1/m", check="positive", doc="Omega_2, lateral (Table 5)"),
    "irregularity.delta_Omega": S("1/m", check="positive", doc="wavenumber step of Eq. 34b"),
    "irregularity.Omega_min": S("1/m", check="positive", doc="lower end of the synthesised wavenumber band"),
    "irregularity.Omega_max": S("1/m", check="positive", doc="upper end of the synthesised wavenumber band"),
    "irregularity.grade_factor.good": S("-", check="positive", doc="scale of grade 3 for 'good'"),
    "irregularity.grade_factor.normal": S("-", check="positive", doc="scale of grade 3 for 'normal'"),
    "irregularity.grade_factor.poor": S("-", check="positive", doc="scale of grade 3 for 'poor'"),
    "irregularity.grade_scales": S("-", "str", choices=("psd", "amplitude"),
                                   doc="whether the grade factor multiplies the PSD or the profile amplitude"),
    "irregularity.fra.k": S("-", check="positive", doc="k of the FRA track spectra (all classes)"),
    "irregularity.fra.Omega_c": S("1/m", check="positive", doc="Omega_c of the FRA track spectra (all classes)"),
    "irregularity.fra.A_v": S("m^2*rad/m", length=6, check="positive",
                              doc="A_v of the FRA classes 1-6 (vertical profile and cross-level)"),
    "irregularity.fra.A_a": S("m^2*rad/m", length=6, check="positive",
                              doc="A_a of the FRA classes 1-6 (alignment and gauge)"),
    "irregularity.fra.Omega_s": S("1/m", length=6, check="positive",
                                  doc="Omega_s of the FRA classes 1-6 (cross-level and gauge)"),
    "irregularity.fra.track_class": S("-", "int", choices=(1, 2, 3, 4, 5, 6),
                                      doc="FRA class (1-6) of the coherent description; the paper's grade 3"),
    "irregularity.coherent.spectra": S("-", "str", choices=("table5", "fra"),
                                       doc="coherent plates: 'table5': each plate keeps the Table 5 spectrum, the "
                                           "split into mean and difference follows the FRA class; 'fra': the four "
                                           "FRA class spectra at their own level"),
    # ----------------------------------------------------------- design codes
    "design_codes.deck_type": S("-", "str", choices=("ballasted", "direct_fastening"),
                                doc="deck type of the deck acceleration limit"),
    "design_codes.deck_acceleration_ballasted": S("m/s^2", check="positive",
                                                  doc="peak deck vertical acceleration limit, ballasted track"),
    "design_codes.deck_acceleration_direct_fastening": S("m/s^2", check="positive",
                                                         doc="peak deck vertical acceleration limit, direct fastening"),
    "design_codes.deck_acceleration_band_min": S("Hz", check="positive",
                                                 doc="lower bound of the cut-off max(f, k f_1, f_3) of the deck "
                                                     "acceleration filter"),
    "design_codes.deck_acceleration_band_f1_factor": S("-", check="positive",
                                                       doc="factor k on f_1 in the cut-off max(f, k f_1, f_3)"),
    "design_codes.deck_acceleration_filter_order": S("-", "int", check="positive",
                                                     doc="order of the zero-phase Butterworth low-pass"),
    "design_codes.deflection_span_ratio_min": S("-", check="positive", doc="minimum span / peak vertical deflection"),
    "design_codes.twist_base_length": S("m", check="positive", doc="length over which the deck twist is measured"),
    "design_codes.twist_speed_1": S("m/s", check="positive", doc="speed up to which twist_limit_1 applies"),
    "design_codes.twist_speed_2": S("m/s", check="positive", doc="speed up to which twist_limit_2 applies"),
    "design_codes.twist_limit_1": S("m", check="positive", doc="deck twist limit for V <= twist_speed_1"),
    "design_codes.twist_limit_2": S("m", check="positive", doc="deck twist limit for V <= twist_speed_2"),
    "design_codes.twist_limit_3": S("m", check="positive", doc="deck twist limit above twist_speed_2"),
    "design_codes.comfort_level": S("-", "str", choices=("very_good", "good", "acceptable"),
                                    doc="comfort level the vehicle vertical acceleration b_v is checked against"),
    "design_codes.comfort_very_good": S("m/s^2", check="positive", doc="b_v limit, very good comfort"),
    "design_codes.comfort_good": S("m/s^2", check="positive", doc="b_v limit, good comfort"),
    "design_codes.comfort_acceptable": S("m/s^2", check="positive", doc="b_v limit, acceptable comfort"),
    "design_codes.iso2631_wk_rms_max": S("m/s^2", check="positive",
                                         doc="limit of the cabin's ISO 2631-1 W_k weighted RMS acceleration"),
    "design_codes.sperling_wz_max": S("-", check="positive", doc="limit of the cabin's Sperling vertical ride index"),
    "design_codes.track_maintenance": S("-", "str", choices=("careful", "standard"),
                                        doc="'careful': EN 1991-2 Phi_2; 'standard': Phi_3"),
    "design_codes.gap_margin_min": S("-", check="positive", doc="minimum smallest gap / nominal gap"),
    # ---------------------------------------------------------------- simple vehicle kinds
    "vehicle_kinds.moving_forces.loads": S("-", "str", choices=("utm_magnets", "axle_train"),
                                           doc="moving_forces kind: 'utm_magnets' (F_o at the 32 magnets of one UTM car) or "
                                               "'axle_train' (the lists below)"),
    "vehicle_kinds.moving_forces.n_axles": S("-", "int", check="positive", doc="moving_forces: number of loads of an axle train"),
    "vehicle_kinds.moving_forces.x": S("m", length="vehicle_kinds.moving_forces.n_axles",
                                       doc="moving_forces: load offsets from the vehicle centre, forward +"),
    "vehicle_kinds.moving_forces.force": S("N", length="vehicle_kinds.moving_forces.n_axles", check="nonnegative",
                                           doc="moving_forces: constant vertical loads, down +"),
    "vehicle_kinds.sprung_mass.n_masses": S("-", "int", check="positive", doc="sprung_mass: number of masses (contacts)"),
    "vehicle_kinds.sprung_mass.x": S("m", length="vehicle_kinds.sprung_mass.n_masses",
                                     doc="sprung_mass: contact offsets from the vehicle centre, forward +"),
    "vehicle_kinds.sprung_mass.mass": S("kg", length="vehicle_kinds.sprung_mass.n_masses", check="positive",
                                        doc="sprung_mass: sprung masses"),
    "vehicle_kinds.sprung_mass.stiffness": S("N/m", length="vehicle_kinds.sprung_mass.n_masses", check="positive",
                                             doc="sprung_mass: suspension stiffnesses"),
    "vehicle_kinds.sprung_mass.damping": S("N s/m", length="vehicle_kinds.sprung_mass.n_masses", check="nonnegative",
                                           doc="sprung_mass: suspension dampings"),
}

SECTION_FILES: dict[str, str] = {
    "vehicle": "utm_vehicle.toml",
    "controller": "utm_controller.toml",
    "guideway": "guideway_25m.toml",
    "irregularity": "irregularity_fra.toml",
    "design_codes": "design_codes.toml",
    "vehicle_kinds": "vehicle_kinds.toml",
}

LEAF_KEYS = {"value", "unit", "source", "note"}


def _section_of(key: str) -> str:
    return key.split(".", 1)[0]


def models_dir() -> Path:
    """The packaged ``models/`` directory (parameter and scenario files).

    Installed, ``models/`` is the subpackage ``maglev_ctrl._models``; imported from a
    source checkout (e.g. ``python -m pytest`` in the repository, which puts the
    checkout first on ``sys.path``) it is the repository's ``models/`` folder.
    """
    try:
        return Path(str(resources.files("maglev_ctrl._models")))
    except ModuleNotFoundError:
        here = Path(__file__).resolve().parents[2] / "models"
        if (here / SECTION_FILES["vehicle"]).is_file():
            return here
        raise


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_scalar(spec: Spec, v: Any, where: str, key: str, item: int | None = None) -> Any:
    def bad(why: str) -> ParameterError:
        at = f" item {item + 1}" if item is not None else ""
        return ParameterError(f"{where}: key '{key}':{at} value {v!r} {why}; expected {spec.expectation()}")

    if spec.kind == "float":
        if not _is_number(v):
            raise bad("is not a number")
        v = float(v)
        if not math.isfinite(v) and not (spec.inf_ok and v == math.inf):
            raise bad("is not finite")
    elif spec.kind == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            raise bad("is not an integer")
    elif spec.kind == "str":
        if not isinstance(v, str):
            raise bad("is not a string")
    elif spec.kind == "bool":
        if not isinstance(v, bool):
            raise bad("is not true/false")
    if spec.choices is not None and v not in spec.choices:
        raise bad("is not an allowed choice")
    if spec.check == "positive" and not v > 0:
        raise bad("is not positive")
    if spec.check == "nonnegative" and not v >= 0:
        raise bad("is negative")
    if spec.check == "fraction" and not (0 <= v < 1):
        raise bad("is outside [0, 1)")
    if spec.check == "nonzero" and v == 0:
        raise bad("is zero")
    return v


def check_value(key: str, value: Any, where: str, lengths: Mapping[str, Any] | None = None) -> Any:
    """Validate one value against the schema; return it normalised (floats, tuples)."""
    if key not in SCHEMA:
        raise ParameterError(f"{where}: unknown key '{key}' (value {value!r}); expected one of the documented keys, "
                             f"see README 'Parameters'")
    spec = SCHEMA[key]
    if spec.length is None:
        if isinstance(value, list):
            raise ParameterError(f"{where}: key '{key}': value {value!r} is a list; expected {spec.expectation()}")
        return _check_scalar(spec, value, where, key)
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f"{where}: key '{key}': value {value!r} is not a list; expected {spec.expectation()}")
    if isinstance(spec.length, int):
        n = spec.length
    elif lengths is not None and spec.length in lengths:
        n = lengths[spec.length]
    else:
        n = None
    if n is not None and len(value) != n:
        raise ParameterError(f"{where}: key '{key}': value {list(value)!r} has {len(value)} items; expected "
                             f"{n} items ({spec.length if isinstance(spec.length, str) else 'fixed'})")
    return tuple(_check_scalar(spec, v, where, key, i) for i, v in enumerate(value))


def _flatten(tree: Mapping[str, Any], where: str, prefix: str = "") -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, node in tree.items():
        key = f"{prefix}{name}"
        if not isinstance(node, dict):
            raise ParameterError(f"{where}: key '{key}': value {node!r} is a bare value; expected a table "
                                 f"{{ value = ..., unit = \"...\", source = \"...\" }}")
        if "value" not in node and node and set(node) <= LEAF_KEYS:
            raise ParameterError(f"{where}: key '{key}': field 'value' is missing (fields {sorted(node)}); expected "
                                 f"{{ value = ..., unit = \"...\", source = \"...\" }}")
        if "value" in node:
            extra = set(node) - LEAF_KEYS
            if extra:
                raise ParameterError(f"{where}: key '{key}': unexpected fields {sorted(extra)}; expected only "
                                     f"value, unit, source and optionally note")
            for f in ("unit", "source"):
                if f not in node or not isinstance(node[f], str):
                    raise ParameterError(f"{where}: key '{key}': field '{f}' is missing or not a string; every "
                                         f"parameter states its unit and its source (paper table/equation or "
                                         f"'assumption: why')")
            out[key] = node
        else:
            out.update(_flatten(node, where, key + "."))
    return out


def _cross_checks(values: Mapping[str, Any], where_of: Mapping[str, str]) -> None:
    """Geometry must match the declared counts and the sensor/magnet assignment."""
    if "irregularity.Omega_min" in values and values["irregularity.Omega_min"] >= values["irregularity.Omega_max"]:
        raise ParameterError(f"{where_of.get('irregularity.Omega_min', '?')}: key 'irregularity.Omega_min': value "
                             f"{values['irregularity.Omega_min']!r}; expected less than irregularity.Omega_max "
                             f"({values['irregularity.Omega_max']!r})")
    if "vehicle.n_bogies" not in values:
        return
    m = values["vehicle.magnets_per_bogie"]
    ns = values["vehicle.sensors_per_bogie"]
    loops = values["vehicle.magnet.loop"]
    w = where_of.get("vehicle.magnet.loop", "?")
    for k, s in enumerate(loops):
        if not 1 <= s <= ns:
            raise ParameterError(f"{w}: key 'vehicle.magnet.loop': value {s!r} (magnet {k + 1}) is not a sensor "
                                 f"number; expected 1..{ns} (vehicle.sensors_per_bogie)")
    for s in range(1, ns + 1):
        if not any(loops[k] == s for k in range(m)):
            raise ParameterError(f"{w}: key 'vehicle.magnet.loop': value {list(loops)!r} assigns no magnet to "
                                 f"sensor {s}; expected every sensor to drive at least one magnet")
    for s in range(1, ns + 1):
        members = [k for k in range(m) if loops[k] == s]
        mean_x = sum(values["vehicle.magnet.x"][k] for k in members) / len(members)
        sx = values["vehicle.sensor.x"][s - 1]
        if abs(mean_x - sx) > 1e-6:
            raise ParameterError(
                f"{where_of.get('vehicle.sensor.x', '?')}: key 'vehicle.sensor.x': value {sx!r} (sensor {s}) is not "
                f"the mean x of the magnets it drives; expected {mean_x:.6g} (mean vehicle.magnet.x of magnets "
                f"{[k + 1 for k in members]})")
        sides = {math.copysign(1.0, values["vehicle.magnet.y"][k]) for k in members}
        sy = math.copysign(1.0, values["vehicle.sensor.y"][s - 1])
        if sides != {sy}:
            raise ParameterError(
                f"{where_of.get('vehicle.sensor.y', '?')}: key 'vehicle.sensor.y': value "
                f"{values['vehicle.sensor.y'][s - 1]!r} (sensor {s}) is not on the side of its magnets; expected "
                f"the same sign as vehicle.magnet.y of magnets {[k + 1 for k in members]}")


@dataclass(frozen=True)
class Params:
    """An immutable, validated parameter set: ``p["vehicle.cabin.mass"]`` gives the SI value."""

    values: Mapping[str, Any]
    units: Mapping[str, str]
    sources: Mapping[str, str]
    origin: Mapping[str, str]  # key -> file (or 'override') it came from

    def __post_init__(self):
        for name in ("values", "units", "sources", "origin"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def __reduce__(self):
        return (Params, tuple(dict(getattr(self, n)) for n in ("values", "units", "sources", "origin")))

    def __getitem__(self, key: str) -> Any:
        try:
            return self.values[key]
        except KeyError:
            raise KeyError(f"parameter '{key}' is not in this parameter set "
                           f"(sections: {sorted({_section_of(k) for k in self.values})})") from None

    def __contains__(self, key: str) -> bool:
        return key in self.values

    def section(self, name: str) -> dict[str, Any]:
        """All values of a section, with the section prefix removed."""
        pre = name + "."
        return {k[len(pre):]: v for k, v in self.values.items() if k.startswith(pre)}

    def with_overrides(self, overrides: Mapping[str, Any] | Iterable[str]) -> "Params":
        """A new set with single values replaced.  ``overrides`` maps keys to values or is a
        list of ``"key=value"`` strings (the CLI's ``--set``)."""
        if not isinstance(overrides, Mapping):
            overrides = dict(parse_set_option(s) for s in overrides)
        vals = dict(self.values)
        origin = dict(self.origin)
        sources = dict(self.sources)
        for key, v in overrides.items():
            if key not in SCHEMA:
                raise ParameterError(f"--set: unknown key '{key}' (value {v!r}); expected one of the keys "
                                     f"documented in README 'Parameters'")
            if key not in vals:
                raise ParameterError(f"--set: key '{key}' (value {v!r}) belongs to section "
                                     f"'{_section_of(key)}', which this parameter set does not contain")
            vals[key] = v
            origin[key] = "override"
            sources[key] = "user override"
        lengths = {k: vals[k] for k in vals if SCHEMA[k].kind == "int" and SCHEMA[k].length is None}
        normalised = {k: check_value(k, v, "--set" if origin[k] == "override" else origin[k], lengths)
                      for k, v in vals.items()}
        _cross_checks(normalised, origin)
        return Params(normalised, self.units, sources, origin)

    def to_dict(self) -> dict[str, Any]:
        """Plain ``{key: value}`` (lists for vectors), e.g. to embed in a result file."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.values.items()}


def read_toml_file(path: str | Path, expected: str) -> tuple[dict[str, Any], str]:
    """Parse one TOML file; return ``(tree, sha256 of its bytes)``.

    Every way a file can fail to be TOML (missing, a folder, unreadable, binary or not
    UTF-8, bad syntax) raises :class:`ParameterError` naming the file and ``expected``
    (what the file should have been)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ParameterError(f"{path}: file not found; expected {expected}") from None
    except IsADirectoryError:
        raise ParameterError(f"{path}: is a folder; expected {expected}") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot be read ({exc.strerror or exc}); expected {expected}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r}); "
                             f"expected {expected}") from None
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML ({exc}); expected TOML syntax, {expected}") from None
    return tree, hashlib.sha256(data).hexdigest()


def _read_toml(path: Path) -> dict[str, Any]:
    return read_toml_file(path, "a TOML parameter file as under models/")[0]


def _load_sections(path: Path, require: Iterable[str] | None = None) -> dict[str, tuple[str, dict]]:
    """Read a file; return {key: (where, leaf)} after checking sections are known and complete."""
    where = str(path)
    tree = _read_toml(path)
    for sec in tree:
        if sec not in SECTION_FILES:
            raise ParameterError(f"{where}: unknown section '{sec}'; expected one of {sorted(SECTION_FILES)}")
    if require is not None:
        for sec in require:
            if sec not in tree:
                raise ParameterError(f"{where}: section '{sec}' is missing; expected a [{sec}] table")
    leaves = _flatten(tree, where)
    for sec in tree:
        needed = {k for k in SCHEMA if _section_of(k) == sec}
        missing = sorted(needed - set(leaves))
        if missing:
            raise ParameterError(f"{where}: section '{sec}' misses key '{missing[0]}'"
                                 + (f" (and {len(missing) - 1} more: {missing[1:]})" if len(missing) > 1 else "")
                                 + f"; expected {SCHEMA[missing[0]].expectation()}. A section given in a file must "
                                   f"be complete")
    _check_leaves({k: (where, leaf) for k, leaf in leaves.items()})
    return {k: (where, leaf) for k, leaf in leaves.items()}


def _check_leaves(leaves: Mapping[str, tuple[str, dict]]) -> dict[str, Any]:
    """Known keys, declared units and valid values; returns the normalised values."""
    where_of = {k: w for k, (w, _) in leaves.items()}
    raw = {k: leaf["value"] for k, (w, leaf) in leaves.items()}
    for k in raw:
        if k not in SCHEMA:
            raise ParameterError(f"{where_of[k]}: unknown key '{k}' (value {raw[k]!r}); expected one of the keys "
                                 f"documented in README 'Parameters'")
        unit = leaves[k][1]["unit"]
        if unit != SCHEMA[k].unit:
            raise ParameterError(f"{where_of[k]}: key '{k}': unit {unit!r}; expected unit {SCHEMA[k].unit!r} "
                                 f"(values are SI; convert the value)")
    lengths = {k: check_value(k, raw[k], where_of[k]) for k in raw
               if SCHEMA[k].kind == "int" and SCHEMA[k].length is None}
    values = {k: check_value(k, v, where_of[k], lengths) for k, v in raw.items()}
    _cross_checks(values, where_of)
    return values


@functools.lru_cache(maxsize=1)
def _default_leaves() -> dict[str, tuple[str, dict]]:
    """The packaged default files, read and checked once per process."""
    leaves: dict[str, tuple[str, dict]] = {}
    for sec, fname in SECTION_FILES.items():
        leaves.update(_load_sections(models_dir() / fname, require=[sec]))
    return leaves


def load_params(files: Iterable[str | Path] = (), overrides: Mapping[str, Any] | Iterable[str] = (),
                defaults: bool = True) -> Params:
    """Load the built-in defaults (if ``defaults``), then each file in order (its sections
    replace earlier ones), then single-value overrides."""
    leaves: dict[str, tuple[str, dict]] = {}
    if defaults:
        leaves.update(_default_leaves())
    for f in files:
        got = _load_sections(Path(f))
        for sec in {_section_of(k) for k in got}:
            for k in [k for k in leaves if _section_of(k) == sec]:
                del leaves[k]
        leaves.update(got)
    if not leaves:
        raise ParameterError("no parameter files given and defaults disabled; expected at least one file")
    where_of = {k: w for k, (w, _) in leaves.items()}
    values = _check_leaves(leaves)
    p = Params(values, {k: leaves[k][1]["unit"] for k in leaves}, {k: leaves[k][1]["source"] for k in leaves},
               where_of)
    if overrides:
        p = p.with_overrides(overrides)
    return p


_DEFAULT: Params | None = None


def default_params() -> Params:
    """The paper's base case (cached; Params is immutable)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_params()
    return _DEFAULT


def parse_set_option(text: str) -> tuple[str, Any]:
    """Parse ``key=value`` where value is a TOML literal (``1.5``, ``"paper"``, ``[1, 2]``);
    a bare word is taken as a string."""
    if "=" not in text:
        raise ParameterError(f"--set: {text!r} has no '='; expected key=value, e.g. controller.k4=30000")
    key, val = text.split("=", 1)
    key, val = key.strip(), val.strip()
    try:
        parsed = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = val
    return key, parsed


def schema_markdown(params: Params | None = None) -> str:
    """The README's parameter table, generated from the schema and the default files."""
    p = params or default_params()
    rows = ["| key | unit | default | source | meaning |", "|---|---|---|---|---|"]
    for k, spec in SCHEMA.items():
        v = p.values.get(k, "")
        if isinstance(v, tuple):
            v = "[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) + "]"
        elif isinstance(v, float):
            v = f"{v:g}"
        src = p.sources.get(k, "").replace("|", "/").replace("*", "\\*")
        doc = spec.doc.replace("|", "/").replace("*", "\\*")
        unit = spec.unit.replace("*", "\\*")
        rows.append(f"| `{k}` | {unit} | {v} | {src} | {doc} |")
    return "\n".join(rows)

"""The registry of result channels and summaries: names, SI units and meaning.

This is the one place that says what a channel or summary key holds.  Result files,
the CLI, sweep tables, the frequency responses of :mod:`maglev_ctrl.analysis.linear` and
the README read their units and descriptions from here.

Channel names: ``vehicle<i>.<model output>`` (e.g. ``vehicle1.bogie1.sensor1.gap``),
``vehicle<i>.position`` and ``span<s>.<point>.<quantity>`` (point ``mid``, ``quarter``
or ``x0.30``: a fraction of the span).  A channel's unit and meaning follow from its last
name component (:data:`QUANTITIES`).  Note that vehicle ``.gap`` and ``.current``
channels are **deviations** from the levitated operating point (nominal gap z_o, its
current), while the summaries ``gap_min_m`` / ``gap_max_m`` are absolute gaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

__all__ = ["Quantity", "QUANTITIES", "Summary", "SUMMARIES", "SWEEP_SUMMARY_KEYS", "unit_of", "meaning_of",
           "per_rail_unit", "summary_unit", "point_label", "girder_channel_names", "unavailable_summaries",
           "unrecorded_summaries",
           "summary_markdown"]


@dataclass(frozen=True)
class Quantity:
    unit: str
    meaning: str


Q = Quantity
QUANTITIES: dict[str, Quantity] = {
    # vehicle outputs (deviations from the levitated static state)
    "gap": Q("m", "air gap DEVIATION from the nominal gap z_o at a sensor (positive: wider); absolute gap = "
                  "z_o + value"),
    "gap_dot": Q("m/s", "rate of the gap deviation"),
    "gap_ddot": Q("m/s^2", "second derivative of the gap deviation"),
    "current": Q("A", "coil current DEVIATION from the levitation operating point, per control loop"),
    "voltage": Q("V", "coil voltage deviation, per control loop"),
    "voltage_ctrl": Q("V", "controller voltage command deviation"),
    "force_z": Q("N", "vertical magnet force deviation from the static force"),
    "force_y": Q("N", "lateral magnet (guidance) force"),
    "rail_force_z": Q("N", "vertical force on the rail"),
    "rail_force_y": Q("N", "lateral force on the rail"),
    "stroke_z": Q("m", "vertical secondary suspension stroke"),
    "stroke_y": Q("m", "lateral secondary suspension stroke"),
    "lateral_offset": Q("m", "lateral offset of a magnet from its rail"),
    "acc_z": Q("m/s^2", "vertical acceleration (z down)"),
    "acc_y": Q("m/s^2", "lateral acceleration"),
    "acc_roll": Q("rad/s^2", "roll angular acceleration"),
    "acc_pitch": Q("rad/s^2", "pitch angular acceleration"),
    "acc_yaw": Q("rad/s^2", "yaw angular acceleration"),
    "position": Q("m", "position along the track of the vehicle's first sensor (as in the paper's Fig. 11)"),
    # girder outputs (absolute, from the undeformed girder)
    "deflection": Q("m", "vertical girder deflection (z down)"),
    "velocity": Q("m/s", "vertical girder velocity"),
    "acceleration": Q("m/s^2", "vertical girder acceleration"),
    "bending_moment": Q("N*m", "girder bending moment"),
    "static_deflection": Q("m", "quasi-static deflection under the moving static magnet forces"),
    "static_bending_moment": Q("N*m", "quasi-static bending moment under the moving static magnet forces"),
    "lateral": Q("m", "lateral girder deflection"),
    "lateral_acceleration": Q("m/s^2", "lateral girder acceleration"),
    "twist": Q("rad", "girder torsion angle"),
    "twist_acceleration": Q("rad/s^2", "girder torsion angular acceleration"),
}

# girder quantities recorded per family at every girder point
GIRDER_QUANTITIES = {"vertical": ("deflection", "acceleration", "bending_moment", "static_deflection",
                                  "static_bending_moment"),
                     "lateral": ("lateral", "lateral_acceleration"),
                     "torsion": ("twist", "twist_acceleration")}


def unit_of(name: str) -> str:
    """SI unit of a channel from its name (``-`` if unknown)."""
    q = QUANTITIES.get(name.rsplit(".", 1)[-1])
    return q.unit if q else "-"


def meaning_of(name: str) -> str:
    q = QUANTITIES.get(name.rsplit(".", 1)[-1])
    return q.meaning if q else ""


def per_rail_unit(name: str) -> str:
    """Unit of a response to a unit (1 m) rail displacement, e.g. ``(m/s^2)/m``."""
    u = unit_of(name)
    if u == "-":
        return "1/m"
    return f"({u})/m" if "/" in u else f"{u}/m"


@dataclass(frozen=True)
class Summary:
    unit: str
    meaning: str
    needs: str = ""  # vehicle channel group the value is computed from (empty: always available)
    sweep: bool = False  # a column of the sweep table


S = Summary
SUMMARIES: dict[str, Summary] = {
    "model": S("-", "vehicle kind: '3d', '2d', 'moving_forces' or 'sprung_mass' (scenario.model)"),
    "magnet_model": S("-", "magnet law of the run: 'linear' (Eqs. 23-24) or 'nonlinear' (Eqs. 18-19 with the "
                           "vehicle.limits) (scenario.magnet_model)"),
    "speed_kmh": S("km/h", "running speed"),
    "n_vehicles": S("-", "vehicles in the train"),
    "simulated_time_s": S("s", "simulated time (of an interrupted run: the part that was integrated)"),
    "dt_s": S("s", "time step"),
    "girder_midspan_deflection_max_m": S("m", "largest midspan deflection of any span", sweep=True),
    "girder_midspan_deflection_static_max_m": S("m", "largest quasi-static midspan deflection of that span",
                                                sweep=True),
    "impact_factor_deflection": S("-", "dynamic / static midspan deflection - 1 (Eq. 50)", sweep=True),
    "girder_midspan_moment_max_Nm": S("N*m", "largest midspan bending moment"),
    "girder_midspan_moment_static_max_Nm": S("N*m", "largest quasi-static midspan bending moment"),
    "impact_factor_moment": S("-", "dynamic / static midspan moment - 1", sweep=True),
    "girder_midspan_acceleration_max_ms2": S("m/s^2", "largest absolute midspan acceleration", sweep=True),
    "girder_midspan_lateral_max_m": S("m", "largest absolute lateral midspan deflection (3D)", sweep=True),
    "cabin_acceleration_max_ms2": S("m/s^2", "largest absolute cabin vertical acceleration", "cabin", sweep=True),
    "cabin_lateral_acceleration_max_ms2": S("m/s^2", "largest absolute cabin lateral acceleration (3D)", "cabin",
                                            sweep=True),
    "gap_deviation_max_m": S("m", "largest absolute gap DEVIATION from the nominal gap at any sensor",
                             sweep=True),
    "current_deviation_max_A": S("A", "largest absolute coil current deviation of any loop", "currents",
                                 sweep=True),
    "gap_min_m": S("m", "smallest ABSOLUTE gap at any sensor (0: contact)", sweep=True),
    "gap_max_m": S("m", "largest ABSOLUTE gap at any sensor (>= 2 z_o: outside the linear model)", sweep=True),
    "physically_valid": S("-", "no gap contact and no gap >= 2 z_o"),
    "interrupted": S("-", "true when the run was interrupted (present only then; the values cover the finished part)"),
    "cabin_wk_rms_ms2": S("m/s^2", "ISO 2631-1 W_k weighted RMS cabin vertical acceleration, vehicle 1", "cabin",
                          sweep=True),
    "cabin_wd_rms_ms2": S("m/s^2", "ISO 2631-1 W_d weighted RMS cabin lateral acceleration, vehicle 1 (3D)",
                          "cabin", sweep=True),
    "cabin_sperling_wz_vertical": S("-", "Sperling ride index W_z, vertical, vehicle 1", "cabin", sweep=True),
}



def _check_summaries() -> dict[str, Summary]:
    """The design-code check entries (:func:`maglev_ctrl.analysis.code_checks.check_summary`):
    value, limit, verdict, name and source of every check, all sweep columns."""
    from ..analysis.code_checks import CHECK_KEYS

    out = {}
    for key, unit in CHECK_KEYS.items():
        what = key.replace("_", " ")
        out[f"check_{key}"] = S(unit, f"design-code check '{what}': value (README 'Real guideways')", sweep=True)
        out[f"check_{key}_limit"] = S(unit, f"design-code check '{what}': limit", sweep=True)
        out[f"check_{key}_verdict"] = S("-", f"design-code check '{what}': 'pass' or 'fail'", sweep=True)
        out[f"check_{key}_name"] = S("-", f"design-code check '{what}': full name (point, band, L_Phi)", sweep=True)
        out[f"check_{key}_source"] = S("-", f"design-code check '{what}': source of the limit", sweep=True)
    return out


def _magnet_summaries() -> dict[str, Summary]:
    """The magnet summaries of :mod:`maglev_ctrl.simulation.magnet_summary`."""
    lin, nl = "linear-magnet run", "nonlinear run"
    return {
        "magnet_linearisation_error_max": S("-", f"{lin}: largest |F_lin - F_nl| / F_o of any magnet, F_nl from "
                                                 "Eq. 18 at its absolute gap and current (the validity figure)",
                                            sweep=True),
        "magnet_linearisation_error_time_s": S("s", f"{lin}: when that largest error occurs"),
        "magnet_linearisation_error_position_m": S("m", f"{lin}: where (the magnet's position along the track)"),
        "magnet_linearisation_error_name": S("-", f"{lin}: at which magnet ('vehicle1.bogie2.magnet3')"),
        "voltage_saturation_time_s": S("s", f"{nl}: time with at least one loop at the chopper voltage limit",
                                       sweep=True),
        "voltage_saturation_worst_loop_time_s": S("s", f"{nl}: time the longest-saturated loop is at the voltage "
                                                       "limit"),
        "voltage_saturation_worst_loop_name": S("-", f"{nl}: that loop ('vehicle1.bogie1.loop2')"),
        "current_saturation_time_s": S("s", f"{nl}: time with at least one loop at the current limit", sweep=True),
        "current_saturation_worst_loop_time_s": S("s", f"{nl}: time the longest-saturated loop is at the current "
                                                       "limit"),
        "current_saturation_worst_loop_name": S("-", f"{nl}: that loop"),
        "contact_events": S("-", f"{nl}: number of contact events (a magnet touches the rail or a skid lands; "
                                 "each is listed in the messages)", sweep=True),
        "contact_first_time_s": S("s", f"{nl}: start of the first contact event"),
        "contact_first_position_m": S("m", f"{nl}: position along the track of that magnet then"),
        "contact_first_magnet_name": S("-", f"{nl}: its magnet"),
        "contact_peak_force_N": S("N", f"{nl}: largest contact force of any event", sweep=True),
        "contact_peak_magnet_name": S("-", f"{nl}: the magnet of that event"),
    }


SUMMARIES.update(_magnet_summaries())
SUMMARIES.update(_check_summaries())
# the check keys that are strings, not numbers, in a summary or sweep row
TEXT_SUMMARY_SUFFIXES = ("_verdict", "_name", "_source")

SWEEP_SUMMARY_KEYS: tuple[str, ...] = tuple(k for k, s in SUMMARIES.items() if s.sweep)


def summary_unit(key: str) -> str:
    s = SUMMARIES.get(key)
    return s.unit if s else "-"


def unrecorded_summaries(vehicle_channels: Iterable[str], keys: Iterable[str] | None = None) -> dict[str, str]:
    """``{key: why}`` for the summaries a run with these ``scenario.output.vehicle_channels``
    cannot compute, because the channel group they need is not recorded."""
    groups = set(vehicle_channels)
    return {k: f"not recorded: scenario.output.vehicle_channels has no {SUMMARIES[k].needs!r} (it has "
               f"{sorted(groups)})"
            for k in (SUMMARIES if keys is None else keys)
            if k in SUMMARIES and SUMMARIES[k].needs and SUMMARIES[k].needs not in groups}


def unavailable_summaries(summary: Mapping[str, Any], vehicle_channels: Iterable[str] = ()) -> dict[str, str]:
    """``{key: why}`` for the summaries that are NaN (not computable in this run)."""
    nan = [k for k, v in summary.items() if isinstance(v, float) and math.isnan(v)]
    why = {**_magnet_reasons(summary, nan), **_kind_reasons(summary.get("model"), nan),
           **unrecorded_summaries(vehicle_channels, nan)}
    return {k: why.get(k, "not available for this run (no such response in this model or layout)") for k in nan}


def _magnet_reasons(summary: Mapping[str, Any], keys: Iterable[str]) -> dict[str, str]:
    """Why a magnet summary (:func:`_magnet_summaries`) is NaN in a run."""
    mm = summary.get("magnet_model")
    out = {}
    for k in keys:
        if not k.startswith(("magnet_linearisation", "voltage_saturation", "current_saturation", "contact_")):
            continue
        if k.startswith("magnet_linearisation"):
            out[k] = "not available: the validity figure is that of a linear-magnet run (scenario.magnet_model = " \
                     "'linear')"
        elif mm == "linear":
            out[k] = "not available: a linear-magnet run has no voltage or current limit and no contact " \
                     "(scenario.magnet_model = 'nonlinear' has)"
        elif k.startswith("contact_"):
            out[k] = "no contact event in this run"
        else:
            out[k] = "not available: that limit is infinite (vehicle.limits)"
    return out


GAP_SUMMARIES = ("gap_deviation_max_m", "gap_min_m", "gap_max_m", "physically_valid")
LOOP_SUMMARIES = ("current_deviation_max_A",)


def _kind_reasons(model: Any, keys: Iterable[str]) -> dict[str, str]:
    """Why a summary cannot exist for a vehicle kind of the registry
    (:data:`maglev_ctrl.vehicle.model.SIMPLE_KINDS`: no gap sensors, no control loops)."""
    from ..vehicle.model import SIMPLE_KINDS

    if model not in SIMPLE_KINDS:
        return {}
    return {k: f"not available: the {model} vehicle has no gap sensors" if k in GAP_SUMMARIES else
            f"not available: the {model} vehicle has no control loops" if k in LOOP_SUMMARIES else
            f"not available: the {model} vehicle has no cabin"
            for k in keys if k in GAP_SUMMARIES + LOOP_SUMMARIES or k.startswith("cabin")} | \
        {k: f"not available: the {model} vehicle has no magnets or control loops" for k in keys
         if k.startswith(("magnet_linearisation", "voltage_saturation", "current_saturation", "contact_"))}


def point_label(fraction: float) -> str:
    """Name of a girder point from its fraction of the span: ``mid``, ``quarter``, ``x0.30``."""
    return {0.5: "mid", 0.25: "quarter"}.get(round(fraction, 12), f"x{fraction:.2f}")


def girder_channel_names(n_spans: int, points: Iterable[float], families: Iterable[str]) -> list[str]:
    """Girder channels a run records: every span, point and quantity of the families with modes."""
    fams = list(families)
    return [f"span{s + 1}.{point_label(f)}.{q}" for s in range(n_spans) for f in points
            for fam in fams for q in GIRDER_QUANTITIES[fam]]


def summary_markdown() -> str:
    """The README's table of summary keys (generated from :data:`SUMMARIES`)."""
    rows = ["| key | unit | meaning | sweep column |", "|---|---|---|---|"]
    for k, s in SUMMARIES.items():
        need = f" (needs the `{s.needs}` channels)" if s.needs else ""
        rows.append(f"| `{k}` | {s.unit.replace('*', chr(92) + '*')} | {s.meaning}{need} | "
                    f"{'yes' if s.sweep else ''} |")
    return "\n".join(rows)

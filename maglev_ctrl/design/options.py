"""The redesign's options as text (the command line's, or a notebook's) mapped onto the
library: ``--gains``, ``--observer``, ``--speeds``, ``--objective``, ``--constraint``,
``--factor-bounds``, ``--observer-bounds``, ``--guideway-positions``, ``--guideway``,
``--plates`` and ``--place``.  Every malformed option raises one
:class:`~maglev_ctrl.config.params.ParameterError` line naming the option and the value."""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Sequence

import numpy as np

from ..config.params import ParameterError
from .redesign import GAINS, OBSERVER_CONSTANTS, RedesignSpec, target_pole

__all__ = ["parse_gains", "parse_observer", "parse_speeds", "parse_kv", "parse_factor_bounds", "parse_place",
           "parse_positions", "redesign_spec", "OBJECTIVE_NAMES", "CONSTRAINT_NAMES"]

OBJECTIVE_NAMES = {"acc": "weight_acc", "gap": "weight_gap", "current": "weight_current"}
CONSTRAINT_NAMES = {"sigma_min": "sigma_min", "ms_max": "ms_max", "current_rms_max_A": "current_rms_max_A",
                    "voltage_rms_max_V": "voltage_rms_max_V", "guideway_sigma_min": "guideway_sigma_min",
                    "guideway_zeta_min": "guideway_zeta_min"}


def parse_gains(text: str) -> tuple[str, ...]:
    gains = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in gains if g not in GAINS]
    if bad or not gains:
        raise ParameterError(f"--gains: value {text!r}; expected a comma-separated list of controller gains "
                             f"among {', '.join(GAINS)}")
    return gains


def parse_observer(text: str) -> tuple[str, ...]:
    """``"T1,T3,V1"``: observer constants to optimise (empty text: none)."""
    names = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in names if g not in OBSERVER_CONSTANTS]
    if bad or len(set(names)) != len(names):
        raise ParameterError(f"--observer: value {text!r}; expected a comma-separated list of distinct observer "
                             f"constants among {', '.join(OBSERVER_CONSTANTS)}")
    return names


def parse_positions(text: str) -> tuple[float, ...]:
    """``"0:25:11"`` (A:B:N, N >= 2 positions from A to B) or ``"5,12.5,20"``: vehicle
    centres from the start of the first span, m."""
    expected = "expected A:B:N (N >= 2 positions from A to B, m) or a comma-separated list of positions in m"
    try:
        if ":" in text:
            a, b, n = text.split(":")
            if int(n) < 2:
                raise ValueError
            vals = [float(v) for v in np.linspace(float(a), float(b), int(n))]
        else:
            vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ParameterError(f"--guideway-positions: value {text!r}; {expected}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ParameterError(f"--guideway-positions: value {text!r}; {expected}")
    return tuple(vals)


def parse_speeds(text: str, what: str = "--speeds") -> tuple[float, ...]:
    """``"20:500:10"`` (start:stop:step, stop included) or ``"100,200,300"``: positive finite km/h."""
    expected = (f"expected start:stop:step with step > 0 and stop >= start (e.g. 20:500:10) or a comma-separated "
                f"list (e.g. 100,200,300) of speeds > 0 in km/h")
    try:
        if ":" in text:
            a, b, c = (float(x) for x in text.split(":"))
            if not (c > 0 and b >= a and math.isfinite(b)):
                raise ValueError
            n = int(math.floor((b - a) / c + 1e-9)) + 1
            vals = [round(a + k * c, 10) for k in range(n)]
        else:
            vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ParameterError(f"{what}: value {text!r}; {expected}") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ParameterError(f"{what}: value {text!r} gives {vals or 'no speed'}; {expected}")
    return tuple(vals)


def parse_kv(items: Iterable[str], what: str, allowed: dict[str, str]) -> dict[str, float]:
    """``["acc=1,gap=2", ...]`` as ``{field: value}`` with names mapped through ``allowed``."""
    out = {}
    for it in items:
        for part in it.split(","):
            if "=" not in part:
                raise ParameterError(f"--{what}: {part!r} has no '='; expected NAME=VALUE with NAME one of "
                                     f"{sorted(allowed)}")
            k, v = (x.strip() for x in part.split("=", 1))
            if k not in allowed:
                raise ParameterError(f"--{what}: unknown name {k!r} (value {v!r}); expected one of {sorted(allowed)}")
            try:
                out[allowed[k]] = float(v)
            except ValueError:
                raise ParameterError(f"--{what}: {k}={v!r} is not a number") from None
            if not math.isfinite(out[allowed[k]]):
                raise ParameterError(f"--{what}: {k}={v!r}; expected a finite number")
    return out


def parse_factor_bounds(text: str, what: str = "--factor-bounds") -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise ParameterError(f"{what}: value {text!r}; expected LO,HI with 0 < LO <= 1 <= HI, e.g. "
                             f"0.25,4") from None
    if not (0 < lo <= 1 <= hi < math.inf):
        raise ParameterError(f"{what}: value {text!r}; expected LO,HI with 0 < LO <= 1 <= HI, e.g. 0.25,4")
    return lo, hi


def parse_place(items: Sequence[str], gains: Sequence[str]) -> list[complex]:
    """``["12:0.7", ...]`` (F_HZ:DAMPING) as target poles; checks there are enough gains."""
    targets = []
    for t in items:
        try:
            f, z = (float(x) for x in t.split(":"))
        except ValueError:
            raise ParameterError(f"--place: {t!r}; expected F_HZ:DAMPING, e.g. 12:0.7") from None
        targets.append(target_pole(f, z))
    if 2 * len(targets) > len(gains):
        raise ParameterError(f"--place: {len(targets)} pole pair(s) need at least {2 * len(targets)} gains; --gains "
                             f"gives {list(gains)}")
    return targets


def redesign_spec(model: str = "3d", grade: str = "normal", gains: str = "k1,k2,k4,k5", speeds: str = "300",
                  objective: Iterable[str] = (), constraint: Iterable[str] = (),
                  factor_bounds: str | None = None, plates: str | None = None, observer: str | None = None,
                  observer_bounds: str | None = None, guideway_positions: str | None = None,
                  guideways: Sequence[str] = ()) -> RedesignSpec:
    """A checked :class:`RedesignSpec` from the command line's option texts (``plates``:
    'independent' or 'coherent'; None keeps the spec's default, the scenarios' one;
    ``guideways``: further scenario files for the guideway constraint)."""
    kw = {"model": model, "grade": grade, "gains": parse_gains(gains), "speeds_kmh": parse_speeds(speeds)}
    if plates is not None:
        kw["plates"] = plates
    if observer:
        kw["observer"] = parse_observer(observer)
    if observer_bounds:
        kw["observer_bounds"] = parse_factor_bounds(observer_bounds, "--observer-bounds")
    if guideway_positions:
        kw["guideway_positions_m"] = parse_positions(guideway_positions)
    if guideways:
        kw["guideway_scenarios"] = tuple(str(g) for g in guideways)
    kw.update(parse_kv(objective, "objective", OBJECTIVE_NAMES))
    kw.update(parse_kv(constraint, "constraint", CONSTRAINT_NAMES))
    if factor_bounds:
        kw["factor_bounds"] = parse_factor_bounds(factor_bounds)
    spec = dataclasses.replace(RedesignSpec(), **kw)
    spec.check()
    return spec

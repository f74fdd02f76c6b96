"""Checks of a prepared run that need the built models but no integration: which
channels the run records, whether a measured profile covers every position the run
reads.  The command line and sweeps call them before the first step."""

from __future__ import annotations

from typing import Iterable

from ..config.params import ParameterError
from .channels import girder_channel_names

__all__ = ["recorded_channels", "check_point_channels", "check_channels", "profile_range_needed", "check_profile_range", "prepare",
           "check_sweep"]

def recorded_channels(sim) -> list[str]:
    """Every channel name the prepared simulation or run plan ``sim`` (anything with the
    ``sc``, ``record`` and ``layout`` of a :class:`~.plan.RunPlan`) will return: the vehicle outputs
    it records (``sim.record``) for every vehicle, and the girder quantities at every span
    and point (lateral and torsion ones in 3D only)."""
    sc = sim.sc
    names = [f"vehicle{i + 1}.position" for i in range(sc.n_vehicles)]
    names += [f"vehicle{i + 1}.{r}" for i in range(sc.n_vehicles) for r in sim.record]
    if sim.layout:
        fams = ("vertical", "lateral", "torsion") if sc.model == "3d" else ("vertical",)
        names += girder_channel_names(sim.layout.n_spans, sc.girder_points, fams)
        names += check_point_channels(sim)
    return names


def check_point_channels(sim) -> list[str]:
    """The girder channels at the design-code check points
    (:meth:`~.girder_output.GirderOutputs.check_points`) of ``sim`` (with ``layout``,
    ``modes``, ``sc`` and ``p``)."""
    from .girder_output import GirderOutputs

    pts = GirderOutputs(sim.layout, sim.modes, sim.sc.girder_points,
                        sim.p["design_codes.twist_base_length"]).check_points()
    return [f"span{s + 1}.{label}.{q}" for s, label, _, qs in pts
            for q in qs + (("static_deflection",) if "deflection" in qs else ())]


def check_channels(sim, channels: Iterable[str], what: str = "--channel") -> None:
    """Raise :class:`ParameterError` for a channel the run would not record."""
    known = set(recorded_channels(sim))
    for ch in channels:
        if ch not in known:
            close = sorted(k for k in known if ch.rsplit(".", 1)[-1] == k.rsplit(".", 1)[-1])[:3]
            raise ParameterError(f"{what}: channel {ch!r} is not recorded by this run; expected one of the run's "
                                 f"channels, e.g. {close or sorted(known)[:3]}")


def profile_range_needed(sim) -> tuple[float, float]:
    """The x range (m) over which the run reads the irregularity profile."""
    rear, front = sim.iface.extent
    reach = sim.sc.speed * (sim.n_steps + 1) * sim.sc.dt_s
    return float(sim.X0.min() + rear), float(sim.X0.max() + front + reach)


def check_profile_range(sim) -> None:
    """A measured profile that does not cover the run (and does not treat the outside as
    zero) is refused with the range it must cover."""
    prof = getattr(sim.profile, "profile", sim.profile)  # the measured profile inside its taper, if wrapped
    x = getattr(prof, "x", None)
    if x is None or getattr(prof, "outside", "error") != "error":
        return
    lo, hi = profile_range_needed(sim)
    if lo < x[0] or hi > x[-1]:
        raise ParameterError(f"{getattr(prof, 'source', 'profile')}: measured range x = [{float(x[0]):.6g}, "
                             f"{float(x[-1]):.6g}] m is too short for this run, which reads x = [{lo:.6g}, "
                             f"{hi:.6g}] m; expected a profile covering that range (or a shorter layout)")


def prepare(config, channels: Iterable[str] = (), stream_to=None):
    """Every pre-run check of a configuration (the run plan's checks, the profile range,
    the requested channels; with ``stream_to`` the folder the histories will be streamed
    to); returns the prepared simulation, which is the one that then runs (nothing is
    compiled here: compilation happens in ``run``)."""
    from .simulate import Simulation

    sim = Simulation(config.scenario, config.params, stream_to=stream_to)
    check_profile_range(sim)
    check_channels(sim, channels)
    return sim


# scenario keys that change which channels a run records
CHANNEL_KEYS = ("scenario.model", "scenario.n_vehicles", "scenario.layout.", "scenario.output.")


def check_sweep(config, axes, channels: Iterable[str]) -> None:
    """Pre-run checks of a sweep: the base configuration in full, and the channels for
    every combination of the axis values that change what a run records (a combination
    the simulation itself rejects is left to its rows, which record the reason)."""
    import itertools

    from .plan import SimulationError, check_run

    sim = prepare(config)
    shaping = [(k, v) for k, v in axes if k.startswith(CHANNEL_KEYS)]
    if not shaping:
        check_channels(sim, channels)
        return
    keys = [k for k, _ in shaping]
    for combo in itertools.product(*[v for _, v in shaping]):
        cfg = config.with_overrides(dict(zip(keys, combo)))
        try:
            plan = check_run(cfg.scenario, cfg.params)  # the cheap checks: no inputs, no compiled code
        except SimulationError:
            continue
        try:
            check_channels(plan, channels)
        except ParameterError as exc:
            where = ", ".join(f"{k}={v!r}" for k, v in zip(keys, combo))
            raise ParameterError(f"{exc} (with --axis {where})") from None

"""The recorded vehicle channels are runtime data: the compiled coupled step returns one
set of outputs (the default groups' and the tracked ones) whatever a run records, and the
run picks its rows out of them by index, so runs that record different channels share
one compiled library and record the same values."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from maglev_ctrl.config.params import models_dir
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.codegen import compiler_available
from maglev_ctrl.simulation.plan import check_run
from maglev_ctrl.simulation.simulate import Simulation

ROOT = Path(__file__).resolve().parents[1]
TRAIN = models_dir() / "train_sec53.toml"
# the shipped train, 2D, on a shortened layout (its own vehicle_channels = gaps, cabin)
TRAIN_2D = {"scenario.model": "2d", "scenario.speed_kmh": 230.0, "scenario.n_vehicles": 3,
            "scenario.layout.run_in_m": 5.0, "scenario.layout.run_out_m": 5.0}
BASE_2D = {"scenario.model": "2d", "scenario.layout.run_in_m": 5.0, "scenario.layout.run_out_m": 5.0}


def test_kernel_outputs_do_not_depend_on_the_recorded_channels():
    """The base case (gaps, currents, forces, cabin), the train (gaps, cabin) and a run
    recording one gap ask the kernel for the same outputs, in the model's output order;
    each run reads its own recorded-then-tracked outputs out of them.  A run recording an
    output outside the default groups (the loop voltages) gets them added in order."""
    base = check_run(load_scenario())
    train = check_run(load_scenario(TRAIN))
    one = check_run(load_scenario(overrides={"scenario.output.vehicle_channels": ["bogie1.sensor1.gap"]}))
    names = base.model.output_names
    assert train.read_outputs != base.read_outputs
    assert train.kernel_outputs == base.kernel_outputs == one.kernel_outputs
    order = [names.index(n) for n in base.kernel_outputs]
    assert order == sorted(order)
    for plan in (base, train, one):
        assert set(plan.read_outputs) <= set(plan.kernel_outputs)
        assert plan.read_outputs[:len(plan.record)] == tuple(plan.record)
    volt = check_run(load_scenario(overrides={"scenario.output.vehicle_channels": ["voltages"]}))
    extra = [n for n in volt.kernel_outputs if n not in base.kernel_outputs]
    assert extra and all(n.endswith(".voltage") for n in extra)
    assert set(base.kernel_outputs) | set(extra) == set(volt.kernel_outputs)
    assert [names.index(n) for n in volt.kernel_outputs] == sorted(names.index(n) for n in volt.kernel_outputs)


def test_base_case_and_train_build_one_kernel():
    """The 2D base case and the shipped train (2D, shortened) have the same coupled-step
    kernels: the same structure hash, which names the compiled library."""
    kernels = [Simulation(load_scenario(path, overrides=ov), compiled=False).window_kernels()
               for path, ov in ((None, BASE_2D), (TRAIN, TRAIN_2D))]
    hashes = [{cm.model_hash() for _, cm, _ in k.values()} for k in kernels]
    assert len(hashes[0]) == 1 and hashes[0] == hashes[1]


def test_recording_fewer_channels_records_the_same_values(short):
    """A run recording only the gaps (2D, short layout, normal irregularity) equals the
    same channels of a default-channel run bit for bit (its vehicle gaps, girder
    channels, positions), and has the same gap and magnet summaries."""
    runs = [Simulation(short.scenario(model="2d", **{"output.vehicle_channels": ch}), compiled=False).run()
            for ch in (["gaps"], ["gaps", "currents", "forces", "cabin"])]
    gaps, full = runs
    assert set(gaps.channels) < set(full.channels)
    assert any(n.endswith(".current") for n in full.channels)
    assert not any(n.endswith(".current") for n in gaps.channels)
    for name in gaps.channels:
        np.testing.assert_array_equal(gaps[name], full[name], err_msg=name)
    assert any(np.abs(gaps[n]).max() > 0 for n in gaps.channels if n.endswith(".gap"))
    for key in ("gap_min_m", "gap_max_m", "gap_deviation_max_m", "magnet_linearisation_error_max",
                "magnet_linearisation_error_time_s", "girder_midspan_deflection_max_m"):
        assert gaps.summary[key] == full.summary[key], key


_COUNT = textwrap.dedent("""
    import json, re, sys
    from maglev_ctrl.config.params import models_dir
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.codegen import cache_dir
    from maglev_ctrl.simulation.simulate import Simulation
    counts = []
    for path, ov in json.loads(sys.argv[1]):
        Simulation(load_scenario(path and models_dir() / path, overrides=ov), compiled=True).run()
        counts.append(sum(bool(re.fullmatch(r"maglev_[0-9a-f]{20}_[0-9]+(_n[0-9a-f]{10})?", p.stem)) for p in cache_dir().glob("*.so")))
    print(json.dumps(counts))
""")


@pytest.mark.slow
def test_base_case_and_train_compile_one_library(tmp_path):
    """In a fresh cache, the 2D base case and then the shipped train (2D, shortened, its
    own vehicle_channels) leave one coupled-step library between them."""
    if compiler_available() is None:
        pytest.skip("no C compiler: nothing is compiled")
    env = {**os.environ, "MAGLEV_CTRL_CACHE": str(tmp_path), "PYTHONPATH": str(ROOT)}
    env.pop("MAGLEV_CTRL_NO_COMPILE", None)
    runs = [[None, BASE_2D], [TRAIN.name, TRAIN_2D]]
    out = subprocess.run([sys.executable, "-c", _COUNT, json.dumps(runs)], env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [1, 1]


def test_nonlinear_ground_phase_shares_its_step_across_recorded_channels(short):
    """The ground phase of the nonlinear vehicle (its compiled vehicle-only step) returns
    the kernel's outputs whatever a run records: a run recording only the gaps uses the
    step of a default-channel run (the same structure hash, which names its library) and
    records the same values bit for bit (2D, short layout, normal irregularity)."""
    from maglev_ctrl.simulation.kernel import ground_solver

    sims = [Simulation(short.scenario(model="2d", magnet_model="nonlinear", **{"output.vehicle_channels": ch}),
                       compiled=False) for ch in (["gaps"], ["gaps", "currents", "forces", "cabin"])]
    steps = [ground_solver(s.model, s.sc.dt_s, s.plan.read_outputs, s.plan.delay, False, s.plan.kernel_outputs)
             for s in sims]
    assert steps[0] is not steps[1] and steps[0].cm.model_hash() == steps[1].cm.model_hash()
    gaps, full = (s.run() for s in sims)
    assert not any(n.endswith(".current") for n in gaps.channels)
    for name in gaps.channels:
        np.testing.assert_array_equal(gaps[name], full[name], err_msg=name)
    assert any(np.abs(gaps[n]).max() > 0 for n in gaps.channels if n.endswith(".gap"))
    for key in ("gap_min_m", "gap_deviation_max_m", "girder_midspan_deflection_max_m"):
        assert gaps.summary[key] == full.summary[key], key

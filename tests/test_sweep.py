"""Speed sweeps: parallel and serial tables are identical, an interrupted sweep resumed
gives the uninterrupted table, a failing run is recorded and the others complete."""

from __future__ import annotations

import json

import pytest

from maglev_ctrl import sweep
from maglev_ctrl.cli import main
from maglev_ctrl.params import ParameterError

BASE = ("scenario.model=\"2d\"", "scenario.layout.run_in_m=10.0", "scenario.layout.run_out_m=5.0",
        "scenario.output.vehicle_channels=[\"gaps\"]")


def spec(speeds=(150.0, 250.0, 350.0), axes=()):
    return sweep.SweepSpec(tuple(speeds), base_overrides=BASE, axes=axes)


def strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_parse_range():
    assert sweep.parse_range("20:500:10")[::24] == [20.0, 260.0, 500.0]
    assert len(sweep.parse_range("20:500:10")) == 49
    assert sweep.parse_range("100,200") == [100.0, 200.0]
    with pytest.raises(ParameterError, match="--speeds"):
        sweep.parse_range("500:20:10")


def test_parallel_equals_serial_and_resume(tmp_path):
    s = spec()
    serial = sweep.run_sweep(s, tmp_path / "a", workers=1, progress=False)
    parallel = sweep.run_sweep(s, tmp_path / "b", workers=2, progress=False)
    assert len(serial) == 3 and all(r["status"] == "ok" for r in serial)
    assert strip(serial) == strip(parallel)
    # peak deflection grows with speed here and matches a single run
    d = [float(r["girder_midspan_deflection_max_m"]) for r in serial]
    assert d[0] > 0.004 and all(float(r["max_abs:span1.mid.deflection"]) >= dd * (1 - 1e-12)
                                for r, dd in zip(serial, d))
    # an interrupted sweep: only the first speed finished; resume completes the same table
    part = sweep.run_sweep(spec(speeds=(150.0,)), tmp_path / "c", workers=1, progress=False)
    assert len(part) == 1
    full = sweep.run_sweep(s, tmp_path / "c", workers=1, resume=True, progress=False)
    assert strip(full) == strip(serial)
    assert json.loads((tmp_path / "c" / "sweep.json").read_text())["version"]


def test_failed_run_is_recorded(tmp_path):
    s = spec(speeds=(200.0,), axes=(("scenario.dt_s", (0.0005, 0.002)),))
    rows = sweep.run_sweep(s, tmp_path, workers=1, progress=False)
    st = {float(r["scenario.dt_s"]): r for r in rows}
    assert st[0.0005]["status"] == "ok"
    assert st[0.002]["status"] == "failed" and "stability limit" in st[0.002]["reason"]


def test_cli_sweep(tmp_path, capsys):
    rc = main(["sweep", "--speeds", "200,300", "--workers", "1", "--out", str(tmp_path), "--json",
               *[a for b in BASE for a in ("--set", b)], "--axis", "scenario.irregularity.grade=good,poor"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(doc["rows"]) == 4
    assert {r["scenario.irregularity.grade"] for r in doc["rows"]} == {"good", "poor"}

"""Speed sweeps: parallel and serial tables are identical, an interrupted sweep resumed
gives the uninterrupted table, a failing run is recorded and the others complete."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from maglev_ctrl.simulation import sweep
from maglev_ctrl.cli import main
from maglev_ctrl.config.params import ParameterError

BASE = ("scenario.model=\"2d\"", "scenario.layout.run_in_m=10.0", "scenario.layout.run_out_m=5.0",
        "scenario.output.vehicle_channels=[\"gaps\"]")


def spec(speeds=(150.0, 250.0, 350.0), axes=()):
    return sweep.SweepSpec(tuple(speeds), base_overrides=BASE, axes=axes)


def assert_same_tables(a, b, rtol=1e-9):
    """Same runs, statuses and reasons; numbers equal to rounding (workers run with one BLAS
    thread, a single process with the default, so sums may differ in the last digits)."""
    assert [r["run_id"] for r in a] == [r["run_id"] for r in b]
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if k == "wall_s":
                continue
            try:
                x, y = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], k
                continue
            assert x == pytest.approx(y, rel=rtol, abs=0) or (np.isnan(x) and np.isnan(y)), k


def test_parse_range():
    assert sweep.parse_range("20:500:10")[::24] == [20.0, 260.0, 500.0]
    assert len(sweep.parse_range("20:500:10")) == 49
    assert sweep.parse_range("100,200") == [100.0, 200.0]
    with pytest.raises(ParameterError, match="--speeds"):
        sweep.parse_range("500:20:10")


@pytest.mark.slow
@pytest.mark.parallel
@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_parallel_equals_serial_and_resume(tmp_path, monkeypatch, method):
    """Two workers (this process and one forked or spawned) give the table of one process."""
    if method == "fork" and sys.platform != "linux":
        pytest.skip("workers are forked on Linux only")
    monkeypatch.setattr(sweep, "worker_start_method", lambda: method)
    s = spec()
    serial = sweep.run_sweep(s, tmp_path / "a", workers=1)
    parallel = sweep.run_sweep(s, tmp_path / "b", workers=2)
    assert len(serial) == 3 and all(r["status"] == "ok" for r in serial)
    assert_same_tables(serial, parallel)
    # peak deflection grows with speed here and matches a single run
    d = [float(r["girder_midspan_deflection_max_m"]) for r in serial]
    assert d[0] > 0.004 and all(float(r["max_abs:span1.mid.deflection"]) >= dd * (1 - 1e-12)
                                for r, dd in zip(serial, d))
    # an interrupted sweep: only the first speed finished; resume completes the same table
    part = sweep.run_sweep(spec(speeds=(150.0,)), tmp_path / "c", workers=1)
    assert len(part) == 1
    full = sweep.run_sweep(s, tmp_path / "c", workers=1, resume=True)
    assert_same_tables(full, serial)
    assert json.loads((tmp_path / "c" / "sweep.json").read_text())["version"]


def test_failed_run_is_recorded(tmp_path):
    s = spec(speeds=(200.0,), axes=(("scenario.dt_s", (0.0005, 0.002)),))
    rows = sweep.run_sweep(s, tmp_path, workers=1)
    st = {float(r["scenario.dt_s"]): r for r in rows}
    assert st[0.0005]["status"] == "ok"
    assert st[0.002]["status"] == "failed" and "stability limit" in st[0.002]["reason"]


def test_cli_sweep(tmp_path, capsys):
    rc = main(["sweep", "--speeds", "200,300", "--workers", "1", "--out", str(tmp_path), "--json",
               *[a for b in BASE for a in ("--set", b)], "--axis", "scenario.irregularity.grade=good,poor"])
    doc = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(doc["rows"]) == 4
    assert (tmp_path / "sweep.png").stat().st_size > 0
    assert {r["scenario.irregularity.grade"] for r in doc["rows"]} == {"good", "poor"}


# --------------------------------------------------------------------------- Sec. 5.3
TRAIN = ("scenario.model=\"2d\"", "scenario.n_vehicles=10", "scenario.vehicle_spacing_m=12.1",
         "scenario.layout.run_in_m=50.0", "scenario.layout.run_out_m=25.0", "scenario.irregularity.grade=\"none\"",
         "scenario.output.vehicle_channels=[\"cabin\"]")


@pytest.fixture(scope="module")
def predicted_kmh():
    from maglev_ctrl.analysis import resonance
    from maglev_ctrl.config.scenario import load_scenario

    rows = resonance.predict(load_scenario(overrides={"scenario.n_vehicles": 10}))
    (r,) = [r for r in rows if r.phenomenon == "girder vertical" and r.mode == 1 and r.i == 1]
    return r.speed_kmh


@pytest.mark.slow
@pytest.mark.parallel
def test_sweep_finds_the_predicted_girder_resonance(tmp_path, predicted_kmh):
    """10 vehicles, d_v = 12.1 m, 25 m span (smooth track, so that only the train's
    periodic loading acts): the midspan acceleration peaks within +-5 % of Eq. (46)'s
    speed (224.5 km/h with this girder's 5.154 Hz), and at 300 km/h it is below 60 % of
    that peak."""
    s = sweep.SweepSpec((190.0, 205.0, 215.0, 225.0, 235.0, 250.0, 300.0), base_overrides=TRAIN,
                        channels=("span1.mid.acceleration",))
    rows = sweep.run_sweep(s, tmp_path, workers=2)
    v = [float(r["scenario.speed_kmh"]) for r in rows]
    a = [float(r["max_abs:span1.mid.acceleration"]) for r in rows]
    v_peak = v[int(max(range(len(a)), key=a.__getitem__))]
    assert abs(v_peak / predicted_kmh - 1) <= 0.05, (v, a)
    assert a[v.index(300.0)] < 0.6 * max(a)


@pytest.mark.slow
def test_cancellation_removes_the_buildup(predicted_kmh):
    """Table 6: at the resonance speed the 25 m girder's acceleration grows from vehicle
    to vehicle (last/first passage peak > 2), while the 30.26 m girder of the same
    frequency (L_b/d_v = 2.5, Eq. 45) shows no build-up (ratio < 1.5)."""
    from maglev_ctrl.analysis.signals import buildup_ratio, passage_peaks
    from maglev_ctrl.config.scenario import load_scenario
    from maglev_ctrl.simulation.simulate import run

    sc = load_scenario(overrides=dict(sweep_kv(TRAIN), **{"scenario.speed_kmh": predicted_kmh}))
    r25 = run(sc)
    r30 = run(sc.replace(span_overrides=({"span_length": 30.26, "elastic_modulus": 6.44e10},)))
    assert buildup_ratio(r25) > 2.0, passage_peaks(r25)
    assert buildup_ratio(r30) < 1.5, passage_peaks(r30)
    # the girders share their first frequency (Table 6), so the comparison is fair
    from maglev_ctrl.guideway.girder import GirderProperties
    from maglev_ctrl.config.params import default_params

    g25 = GirderProperties.from_params(default_params())
    g30 = GirderProperties.from_params(default_params(), span_length=30.26, elastic_modulus=6.44e10)
    assert g30.frequency("vertical", 1) == pytest.approx(g25.frequency("vertical", 1), rel=0.005)


def sweep_kv(sets):
    from maglev_ctrl.config.params import parse_set_option

    return dict(parse_set_option(s) for s in sets)


@pytest.mark.slow
@pytest.mark.parallel
def test_dask_cluster_gives_the_local_table(tmp_path):
    """The same sweep on a Dask LocalCluster (2 worker processes) and in one process."""
    distributed = pytest.importorskip("distributed")
    s = spec(speeds=(180.0, 320.0))
    local = sweep.run_sweep(s, tmp_path / "local", workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        remote = sweep.run_sweep(s, tmp_path / "dask", client=client)
    assert_same_tables(remote, local)


def test_resume_refuses_another_configuration(tmp_path):
    sweep.run_sweep(spec(speeds=(200.0,)), tmp_path, workers=1)
    b = sweep.SweepSpec((200.0,), base_overrides=BASE + ("controller.k4=30000",))
    with pytest.raises(ParameterError, match=r"other inputs: --set"):
        sweep.run_sweep(b, tmp_path, workers=1, resume=True)
    assert sweep.run_id({"scenario.speed_kmh": 200.0}, b) != sweep.run_id({"scenario.speed_kmh": 200.0},
                                                                          spec(speeds=(200.0,)))


def test_killed_sweep_resumes_to_the_uninterrupted_table(tmp_path):
    """A sweep process killed (SIGKILL) after its first finished run, then resumed, gives
    the same table as a sweep that ran through."""
    import csv
    import subprocess
    import sys
    import time

    args = ["sweep", "--speeds", "150:400:50", "--workers", "1", *[a for b in BASE for a in ("--set", b)]]
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "maglev_ctrl.cli", *args, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    table = out / "sweep.csv"
    t0 = time.time()
    while time.time() - t0 < 300:
        if table.exists() and len(table.read_text().splitlines()) >= 2:
            break
        time.sleep(0.005)
    proc.kill()
    proc.wait()
    n_before = len(table.read_text().splitlines()) - 1
    assert 1 <= n_before < 6, n_before  # six runs: some left to resume however fast they are
    assert main([*args, "--out", str(out), "--resume"]) == 0
    assert main([*args, "--out", str(tmp_path / "through")]) == 0

    def rows(p):
        with open(p / "sweep.csv", newline="") as fh:
            return sorted((tuple((k, v) for k, v in r.items() if k != "wall_s") for r in csv.DictReader(fh)))

    assert rows(out) == rows(tmp_path / "through")


def test_sweep_records_version_parameters_and_scenario(tmp_path):
    sweep.run_sweep(spec(speeds=(200.0,)), tmp_path, workers=1)
    meta = json.loads((tmp_path / "sweep.json").read_text())
    from maglev_ctrl import __version__

    assert meta["version"] == __version__
    assert meta["params"]["controller.k4"] == 26400.0
    assert meta["scenario"]["model"] == "2d" and meta["scenario"]["run_in_m"] == 10.0


def test_longest_first_orders_runs_by_cost():
    """The workers get the costliest runs first: vehicle-steps grow with the number of
    vehicles and as 1 / speed (three vehicles at 100 km/h cost less than one at 20 km/h)."""
    spec = sweep.SweepSpec((500.0, 20.0, 100.0), axes=(("scenario.n_vehicles", (1, 3)),))
    order = [(r["scenario.n_vehicles"], r["scenario.speed_kmh"]) for r in sweep.longest_first(spec, spec.runs())]
    assert order == [(3, 20.0), (1, 20.0), (3, 100.0), (1, 100.0), (3, 500.0), (1, 500.0)]


@pytest.mark.slow
@pytest.mark.parallel
def test_ctrl_c_on_two_workers_keeps_whole_rows_and_resumes(tmp_path):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) during a sweep on two
    workers, the calling process and one spawned worker both busy with runs: exit 130, the
    table holds whole rows only, and --resume completes it to the table of a sweep that ran
    through (the runs of the two processes are recorded as they finish, under one lock)."""
    import csv
    import os
    import signal
    import subprocess
    import sys
    import time

    speeds = "150:350:25"
    args = ["sweep", "--speeds", speeds, "--workers", "2", "--quiet", *[a for b in BASE for a in ("--set", b)]]
    out = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "maglev_ctrl.cli", *args, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    table = out / "sweep.csv"
    t0 = time.time()
    while time.time() - t0 < 300 and proc.poll() is None:
        if table.exists() and len(table.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode in (130, 0), err
    assert "Traceback" not in err, err
    with open(table, newline="") as fh:
        cut = list(csv.DictReader(fh))
    assert all(r["status"] == "ok" and r["wall_s"] for r in cut)  # whole rows, nothing torn
    assert proc.returncode == 0 or len(cut) < 9
    assert main([*args, "--out", str(out), "--resume"]) == 0
    assert main([*args[:4], "1", *args[5:], "--out", str(tmp_path / "through")]) == 0
    a = sweep.read_table(out / "sweep.csv")
    b = sweep.read_table(tmp_path / "through" / "sweep.csv")
    assert len(a) == 9
    assert_same_tables(a, b)


def test_workers_are_forked_only_from_a_single_thread():
    """A fork copies only the calling thread (a lock another thread holds would stay held in
    the child): with a second thread alive the workers are spawned."""
    import threading

    alone = threading.active_count() == 1
    assert sweep.worker_start_method() == ("fork" if alone and sys.platform == "linux" else "spawn")
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        assert sweep.worker_start_method() == "spawn"
    finally:
        release.set()
        other.join()

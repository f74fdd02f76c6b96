"""Streaming a run's stored histories to disk (``Simulation(..., stream_to=folder)``,
``simulate --out DIR --stream``): the same result bit for bit, the histories out of the
process's memory, an interrupted run's finished part kept, a damaged or foreign folder
refused with one line."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maglev_ctrl.cli import main
from maglev_ctrl.config.scenario import VEHICLE_GROUPS, load_scenario
from maglev_ctrl.simulation.history_store import INDEX, HistoryError
from maglev_ctrl.simulation.output import MANIFEST, OutputError, manifest_state
from maglev_ctrl.simulation.plan import check_run, history_bytes
from maglev_ctrl.simulation.results import SimulationResult
from maglev_ctrl.simulation.simulate import Simulation, SimulationError

ROOT = str(Path(__file__).resolve().parents[1])


def _same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return a == b and type(a) is type(b)


def _assert_same_result(ref: SimulationResult, got: SimulationResult) -> None:
    """Every channel (names, order, values: bit for bit), the time axis, every summary
    value and message, the scenario and parameters."""
    assert list(got.channels) == list(ref.channels)
    assert np.array_equal(got.time, ref.time)
    for name, v in ref.channels.items():
        assert got[name].dtype == v.dtype and np.array_equal(got[name], v), name
    assert list(got.summary) == list(ref.summary)
    bad = [k for k in ref.summary if not _same_value(ref.summary[k], got.summary[k])]
    assert not bad, {k: (ref.summary[k], got.summary[k]) for k in bad}
    assert got.messages == ref.messages and got.complete == ref.complete
    assert got.metadata()["scenario"] == ref.metadata()["scenario"]
    assert got.metadata()["params"] == ref.metadata()["params"]


CASES = {
    "base case": {"scenario.irregularity.grade": "normal"},
    # several vehicles over two spans (girder channels of both), every 3rd sample kept
    "2 spans, 3 vehicles, record_every 3": {"scenario.layout.n_spans": 2, "scenario.n_vehicles": 3,
                                            "scenario.vehicle_spacing_m": 25.0, "scenario.output.record_every": 3,
                                            "scenario.layout.run_in_m": 20.0, "scenario.layout.run_out_m": 10.0},
}


@pytest.mark.parametrize("case", list(CASES))
def test_streamed_result_equals_the_in_memory_one_bit_for_bit(case, tmp_path):
    sc = load_scenario(overrides=CASES[case])
    ref = Simulation(sc).run()
    got = Simulation(sc, stream_to=tmp_path / "run").run()
    assert got.source == tmp_path / "run" and ref.source is None
    # every stored history is read from its file; the positions and the quasi-static
    # reference (computed at the end) come from the small archive
    stored = {n for n in got.channels if isinstance(got[n], np.memmap)}
    assert stored == {n for n in got.channels if not n.endswith(".position") and ".static_" not in n}
    assert any(n.startswith("span2.") for n in stored) == (sc.n_spans == 2)
    _assert_same_result(ref, got)
    again = SimulationResult.open(tmp_path / "run")  # the folder alone is the whole result
    _assert_same_result(ref, again)
    assert again.to_pandas().equals(ref.to_pandas())
    doc = manifest_state(tmp_path / "run")
    assert doc["state"] == "complete" and doc["n_samples"] == len(ref.time)
    assert sorted(doc["files"]) == sorted(p.name for p in (tmp_path / "run").iterdir() if p.name != MANIFEST)


def test_streamed_histories_have_the_planned_size_on_disk(tmp_path):
    """The block files hold every stored channel (8 bytes a sample) and the estimate the
    disk check uses covers them; the memory estimate leaves them out."""
    sc = load_scenario(overrides=CASES["2 spans, 3 vehicles, record_every 3"])
    res = Simulation(sc, stream_to=tmp_path).run()
    index = json.loads((tmp_path / INDEX).read_text())
    on_disk = sum((tmp_path / f).stat().st_size for f in index["files"])
    samples = sum(spec["shape"][0] * spec["shape"][1] for spec in index["files"].values())
    assert samples == sum(1 for _, f, _ in index["channels"] if f in index["files"]) * len(res.time)
    assert 0 < on_disk - 8 * samples <= 128 * len(index["files"])  # the .npy headers only
    assert 8 * samples <= history_bytes(check_run(sc)) <= 1.5 * 8 * samples


def test_memory_estimate_of_a_streamed_run_leaves_the_histories_out(tmp_path):
    """A long run: streamed, the estimate drops by the histories less the batches waiting
    to be written (2 x BATCH steps of every channel)."""
    from maglev_ctrl.simulation.history_store import BATCH

    sc = load_scenario(overrides=RSS_CASE)
    mem, streamed = check_run(sc), check_run(sc, stream_to=tmp_path)
    hist = history_bytes(mem)
    assert mem.memory_bytes - streamed.memory_bytes == pytest.approx(hist * (1 - 2 * BATCH / mem.n_steps), rel=1e-9)
    assert mem.memory_bytes - streamed.memory_bytes >= 0.85 * hist


_RSS_CHILD = r"""
import json, resource, sys
from maglev_ctrl.config.scenario import load_scenario
from maglev_ctrl.simulation.plan import history_bytes
from maglev_ctrl.simulation.simulate import Simulation
sim = Simulation(load_scenario(overrides=json.loads(sys.argv[1])), stream_to=sys.argv[2] or None)
res = sim.run()
assert res.complete and len(res.time) == sim.n_steps
peak = 1024 * resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:  # Linux: ru_maxrss also holds the resident size of the forked parent image before exec
    peak = 1024 * int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM:")).split()[1])
except (OSError, StopIteration):
    pass
print(json.dumps({"peak_bytes": peak, "histories_bytes": history_bytes(sim.plan)}))
"""

# ten 3D vehicles recording every output group over 600 m of irregular rigid ground
# (24 k steps): about 250 MB of histories, 3 s of CPU a run
RSS_CASE = {"scenario.layout.rigid_track": True, "scenario.layout.run_in_m": 600.0,
            "scenario.layout.run_out_m": 0.0, "scenario.output.vehicle_channels": list(VEHICLE_GROUPS),
            "scenario.n_vehicles": 10, "scenario.vehicle_spacing_m": 25.0}


def _peak_rss(stream_to: str) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p)}
    out = subprocess.run([sys.executable, "-c", _RSS_CHILD, json.dumps(RSS_CASE), stream_to], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_streaming_keeps_the_histories_out_of_the_process_memory(tmp_path):
    """Peak resident memory (VmHWM, else ru_maxrss) of the same run in two fresh processes: streamed,
    it is lower by at least 70 % of the histories' bytes (the written samples sit in the
    operating system's file cache, not in the process)."""
    # the same compiled code, built here first: neither child compiles (a compile's memory
    # would count in its peak)
    Simulation(load_scenario(overrides={**RSS_CASE, "scenario.layout.run_in_m": 30.0})).run()
    in_memory = _peak_rss("")
    streamed = _peak_rss(str(tmp_path / "run"))
    hist = in_memory["histories_bytes"]
    assert hist >= 200e6
    saved = in_memory["peak_bytes"] - streamed["peak_bytes"]
    assert saved >= 0.7 * hist, (in_memory, streamed)


def test_interrupted_stream_keeps_every_finished_step(tmp_path, short):
    sc = short.scenario(**{"layout.n_spans": 2, "n_vehicles": 2, "vehicle_spacing_m": 25.0})
    ref = Simulation(sc).run()

    def stop_half_way(fraction: float) -> None:
        if fraction >= 0.5:
            raise KeyboardInterrupt

    got = Simulation(sc, stream_to=tmp_path).run(on_progress=stop_half_way)
    assert not got.complete and 0 < len(got.time) < len(ref.time)
    for r in (got, SimulationResult.open(tmp_path)):
        assert r.complete is False and r.summary["interrupted"] is True
        assert list(r.channels) == list(ref.channels)
        n = len(r.time)
        for name, v in r.channels.items():
            assert len(v) == n and np.array_equal(v, ref.channels[name][:n]), name
    doc = manifest_state(tmp_path)
    assert doc["state"] == "interrupted" and doc["n_samples"] == len(got.time)
    assert doc["simulated_time_s"] == pytest.approx(len(got.time) * sc.dt_s, rel=1e-12)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["n_samples"] == len(got.time)


@pytest.fixture(scope="module")
def streamed_folder(tmp_path_factory, short):
    d = tmp_path_factory.mktemp("streamed")
    Simulation(short.scenario(), stream_to=d).run()
    return d


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def test_open_refuses_a_truncated_history_file(streamed_folder, tmp_path):
    d = _copy(streamed_folder, tmp_path / "copy")
    victim = d / "history-vehicle1.npy"
    size = victim.stat().st_size
    with open(victim, "r+b") as fh:
        fh.truncate(size - 8)  # one sample short
    with pytest.raises(HistoryError) as err:
        SimulationResult.open(d)
    msg = str(err.value)
    assert str(victim) in msg and f"{size - 8} bytes, expected {size}" in msg and "\n" not in msg


def test_csv_of_a_streamed_result_is_the_in_memory_csv_written_in_bounded_memory(streamed_folder, short, tmp_path,
                                                                                  monkeypatch):
    """``SimulationResult.open(DIR).to_csv`` writes the same bytes as the same run held in
    memory, reading its memory-mapped histories block by block: the largest traced
    allocation while writing (after a first call, which also imports and sets up) is
    below half of the histories' bytes; a table built whole would need all of them
    (measured: 0.29 of them, mostly fixed buffers, with two samples per block)."""
    import tracemalloc

    from maglev_ctrl.simulation import results

    ref = Simulation(short.scenario()).run().to_csv(tmp_path / "memory.csv").read_bytes()
    res = SimulationResult.open(streamed_folder)
    hist = sum(v.nbytes for v in res.channels.values())
    monkeypatch.setattr(results, "CSV_BLOCK_ROWS", 2)
    res.to_csv(tmp_path / "first.csv")
    tracemalloc.start()
    try:
        path = res.to_csv(tmp_path / "streamed.csv")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert path.read_bytes() == ref
    assert len(res.time) > 100 and peak < 0.5 * hist, (peak, hist)


def test_open_refuses_a_file_whose_header_does_not_match_the_index(streamed_folder, tmp_path):
    d = _copy(streamed_folder, tmp_path / "copy")
    victim = d / "history-vehicle1.npy"
    shape = json.loads((d / INDEX).read_text())["files"][victim.name]["shape"]
    size = victim.stat().st_size
    np.save(victim, np.zeros(shape, dtype=">f8"))  # same size, other byte order
    assert victim.stat().st_size == size
    with pytest.raises(HistoryError, match=f"{victim}: header says shape .*>f8"):
        SimulationResult.open(d)


def test_a_folder_with_someone_elses_file_is_refused_before_the_run(tmp_path, short, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="notes.txt"):
        Simulation(short.scenario(), stream_to=tmp_path)
    rc = main(["simulate", "--json", "--out", str(tmp_path), "--stream", *short.cli_args()])
    err = capsys.readouterr()
    assert rc == 2 and err.out == "" and "notes.txt" in err.err and err.err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_streaming_into_an_earlier_result_folder_replaces_it(tmp_path, short, capsys):
    assert main(["simulate", "--json", "--out", str(tmp_path), *short.cli_args(), "--set",
                 "scenario.model=2d"]) == 0
    assert (tmp_path / "result.npz").exists()
    capsys.readouterr()
    res = Simulation(short.scenario(), stream_to=tmp_path).run()
    names = {p.name for p in tmp_path.iterdir()}
    assert "result.npz" not in names and "result.csv" not in names and "time_histories.png" not in names
    assert set(manifest_state(tmp_path)["files"]) == names - {MANIFEST}
    assert np.array_equal(SimulationResult.open(tmp_path)["vehicle1.bogie1.sensor1.gap"],
                          res["vehicle1.bogie1.sensor1.gap"])


def test_cli_stream_writes_the_folder_and_prints_json_only(tmp_path, short, capsys):
    rc = main(["simulate", "--json", "--out", str(tmp_path / "out"), "--stream", *short.cli_args()])
    cap = capsys.readouterr()
    assert rc == 0
    doc = json.loads(cap.out)  # stdout holds only the JSON document
    d = tmp_path / "out"
    assert set(doc["files"]) == {"histories", "summary", "figure"}
    for f in doc["files"].values():
        assert Path(f).stat().st_size > 0
    names = {p.name for p in d.iterdir()}
    assert not names & {"result.csv", "result.npz"} and {INDEX, "summary.json", "time_histories.png"} <= names
    assert set(manifest_state(d)["files"]) == names - {MANIFEST}
    summary = json.loads((d / "summary.json").read_text())
    assert "inputs" in summary and summary["summary"] == doc["summary"]
    res = SimulationResult.open(d)
    assert res.summary["gap_min_m"] == doc["summary"]["gap_min_m"]


def test_cli_stream_needs_out(capsys, short):
    rc = main(["simulate", "--stream", *short.cli_args()])
    err = capsys.readouterr().err
    assert rc == 2 and "--stream" in err and "--out" in err and err.count("\n") == 1


def test_streamed_run_refused_when_the_disk_cannot_hold_the_histories(tmp_path, short, monkeypatch):
    import shutil

    sc = short.scenario()
    need = history_bytes(check_run(sc))
    real = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real._replace(free=need - 1))
    with pytest.raises(SimulationError, match=r"streams about .* GiB of histories.*record_every"):
        check_run(sc, stream_to=tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real._replace(free=need))
    assert check_run(sc, stream_to=tmp_path).stream_to == tmp_path


def test_memory_error_suggests_streaming():
    with pytest.raises(SimulationError, match=r"needs about .*stream the histories to disk.*record_every"):
        check_run(load_scenario(overrides={"scenario.dt_s": 1e-8}))


@pytest.mark.cvodes
def test_streamed_cvodes_run_equals_the_in_memory_one(tmp_path, short):
    """The CVODES reference path records through the same store."""
    sc = short.scenario(integrator="cvodes", model="2d")
    ref = Simulation(sc).run()
    got = Simulation(sc, stream_to=tmp_path).run()
    assert isinstance(got["vehicle1.bogie1.sensor1.gap"], np.memmap)
    _assert_same_result(ref, got)
    _assert_same_result(ref, SimulationResult.open(tmp_path))


def test_a_failed_run_leaves_no_result_and_the_next_run_clears_its_files(tmp_path, short):
    """A run that fails (here its progress callback raises an error) leaves temporary files
    and the manifest state ``running``: the folder does not open as a result, and the next
    run into it removes them."""
    def fail(fraction: float) -> None:
        if fraction > 0.3:
            raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError):
        Simulation(short.scenario(), stream_to=tmp_path).run(on_progress=fail)
    assert manifest_state(tmp_path)["state"] == "running"
    assert any(p.name.endswith(".part") for p in tmp_path.iterdir())
    with pytest.raises(HistoryError, match=INDEX):
        SimulationResult.open(tmp_path)
    res = Simulation(short.scenario(), stream_to=tmp_path).run()
    assert res.complete and not any(p.name.endswith(".part") for p in tmp_path.iterdir())
    assert manifest_state(tmp_path)["state"] == "complete"

"""Faults at the command line: every bad input, unusable output location and interrupt
ends with the documented exit status and ONE line naming the thing at fault, before any
long work, and nothing that was finished is lost (files complete, samples > 0, tables
readable by pandas and equal to an uninterrupted run).

Exit statuses (README 'Exit status'): 0 done, 1 physically invalid, 2 bad input or
unusable output, 3 internal error, 130 interrupted.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from maglev_ctrl.cli import main
from maglev_ctrl.simulation.output import MANIFEST
from maglev_ctrl.simulation.results import SimulationResult

pd = pytest.importorskip("pandas")

SHORT = ["--set", "scenario.layout.run_in_m=10.0", "--set", "scenario.layout.run_out_m=5.0",
         "--set", "scenario.model=2d"]
SWEEP = SHORT + ["--set", 'scenario.output.vehicle_channels=["gaps"]', "--workers", "1"]


def run_cli(argv, capsys):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def one_line(err: str, *needles: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# --------------------------------------------------------------------------- outputs (issue 9.1)
def test_out_onto_an_existing_file_is_refused_before_the_run(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("someone's file")
    t0 = time.perf_counter()
    rc, out, err = run_cli(["simulate", "--out", str(f), *SHORT], capsys)
    assert rc == 2 and out == ""
    one_line(err, str(f), "not a folder")
    assert time.perf_counter() - t0 < 1.0  # before any model is built
    assert f.read_text() == "someone's file"


@pytest.mark.parametrize("where", ["under_a_file", "proc"])
def test_out_that_cannot_be_created_is_refused(tmp_path, capsys, where):
    if where == "under_a_file":
        (tmp_path / "f").write_text("x")
        target = tmp_path / "f" / "sub"
    else:
        target = Path("/proc/maglev_ctrl_out_test")
    rc, out, err = run_cli(["simulate", "--out", str(target), *SHORT], capsys)
    assert rc == 2 and out == ""
    one_line(err, str(target))


def test_out_not_writable_is_refused(tmp_path, capsys):
    if os.geteuid() == 0:
        target = Path("/sys/kernel")  # not writable even for root
    else:
        target = tmp_path / "ro"
        target.mkdir()
        target.chmod(0o500)
    rc, out, err = run_cli(["simulate", "--out", str(target), *SHORT], capsys)
    assert rc == 2
    one_line(err, str(target), "not writable")


def test_folder_with_foreign_files_is_refused_and_left_alone(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    rc, out, err = run_cli(["simulate", "--out", str(tmp_path), *SHORT], capsys)
    assert rc == 2
    one_line(err, str(tmp_path), "notes.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_reused_folder_holds_one_run_only(tmp_path, capsys):
    rc, _, _ = run_cli(["simulate", "--out", str(tmp_path), *SHORT], capsys)
    assert rc == 0 and (tmp_path / "result.csv").exists()
    rc, _, err = run_cli(["simulate", "--out", str(tmp_path), "--no-csv", *SHORT,
                          "--set", "scenario.speed_kmh=200"], capsys)
    assert rc == 0
    assert "removed earlier files not rewritten: result.csv" in err
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([MANIFEST, "result.npz", "summary.json", "time_histories.png"])
    assert json.loads((tmp_path / MANIFEST).read_text())["state"] == "complete"
    # every file is of the second run
    assert json.loads((tmp_path / "summary.json").read_text())["scenario"]["speed_kmh"] == 200.0
    assert SimulationResult.from_npz(tmp_path / "result.npz").scenario["speed_kmh"] == 200.0


def test_failed_write_loses_no_result(tmp_path, capsys, monkeypatch):
    """The disk fills while writing: the summary was printed already, the exit status is 2
    with one line, and no half file is left."""
    def full(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(SimulationResult, "to_npz", full)
    rc, out, err = run_cli(["simulate", "--out", str(tmp_path), *SHORT], capsys)
    assert rc == 2
    assert "gap_min_m" in out and "girder_midspan_deflection_max_m" in out
    one_line(err, str(tmp_path), "No space left", "results printed are complete")
    assert not (tmp_path / "result.npz").exists() and not list(tmp_path.glob(".*.part"))


def test_failed_write_with_json_still_gives_the_document(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(SimulationResult, "to_csv", lambda self, p: (_ for _ in ()).throw(OSError(5, "I/O error")))
    rc, out, err = run_cli(["simulate", "--json", "--out", str(tmp_path), *SHORT], capsys)
    doc = json.loads(out)
    assert rc == 2 and doc["summary"]["gap_min_m"] > 0 and "I/O error" in doc["write_error"]


def test_atomic_write_keeps_the_old_file_on_error(tmp_path):
    from maglev_ctrl.simulation.atomic import atomic_write

    f = tmp_path / "a.txt"
    f.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(f) as fh:
            fh.write("new, half")
            raise KeyboardInterrupt
    assert f.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_redesign_out_checked_before_the_solve(tmp_path, capsys):
    rc, out, err = run_cli(["redesign", "--place", "12:0.7", "--out", str(tmp_path)], capsys)
    assert rc == 2 and out == ""
    one_line(err, str(tmp_path), "is a folder")


def test_redesign_prints_before_writing(tmp_path, capsys, monkeypatch):
    from maglev_ctrl.design import redesign as rd

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rd, "write_controller_toml", broken)
    rc, out, err = run_cli(["redesign", "--place", "12:0.7", "--out", str(tmp_path / "c.toml")], capsys)
    assert rc == 2 and "gains_after" in out
    one_line(err, "c.toml", "No space left")


# --------------------------------------------------------------------------- result files (9.9)
@pytest.fixture(scope="module")
def written(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    rc = main(["simulate", "--quiet", "--out", str(d), *SHORT, "--set",
               'scenario.output.vehicle_channels=["gaps", "cabin"]'])
    assert rc == 0
    return d


def test_result_csv_reads_with_plain_pandas(written):
    df = pd.read_csv(written / "result.csv")
    r = SimulationResult.from_npz(written / "result.npz")
    assert len(df) == len(r.time) > 100
    assert df.columns[0] == "time_s" and "vehicle1.bogie1.sensor1.gap [m]" in df.columns
    np.testing.assert_allclose(df["span1.mid.deflection [m]"], r["span1.mid.deflection"], rtol=1e-8, atol=1e-15)


def test_summary_json_carries_scenario_parameters_and_reasons(written):
    doc = json.loads((written / "summary.json").read_text())
    assert doc["schema"] == "maglev_ctrl.summary/1" and doc["complete"] is True and doc["interrupted"] is False
    assert doc["scenario"]["model"] == "2d" and doc["params"]["controller.k4"] == 26400.0
    assert doc["units"]["gap_min_m"] == "m"
    # currents were not recorded: no silent NaN, a reason
    assert "current_deviation_max_A" not in doc["summary"]
    assert "'currents'" in doc["not_available"]["current_deviation_max_A"]
    assert doc["n_samples"] == len(SimulationResult.from_npz(written / "result.npz").time)


def test_gap_channels_are_documented_as_deviations():
    from maglev_ctrl.simulation.channels import SUMMARIES, meaning_of

    assert "DEVIATION" in meaning_of("vehicle1.bogie1.sensor1.gap")
    assert "ABSOLUTE" in SUMMARIES["gap_min_m"].meaning and "DEVIATION" in SUMMARIES["gap_deviation_max_m"].meaning


def test_to_pandas_without_pandas_names_the_extra(monkeypatch):
    r = SimulationResult(np.zeros(2), {"a.gap": np.zeros(2)}, {}, {}, {}, "0")
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ModuleNotFoundError, match=r'pip install "maglev_ctrl\[pandas\]"'):
        r.to_pandas()


# --------------------------------------------------------------------------- tracebacks (9.5)
@pytest.fixture
def bad_files(tmp_path):
    b = tmp_path / "binary.toml"
    b.write_bytes(bytes(range(256)))
    latin = tmp_path / "latin1.toml"
    latin.write_bytes("[scenario]\n# caf\xe9\nspeed_kmh = 200.0\n".encode("latin-1"))
    nul = tmp_path / "nul.toml"
    nul.write_bytes(b"\x00\x00[controller]\n")
    return {"binary": b, "latin": latin, "nul": nul, "folder": tmp_path}


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--params", "{binary}"], "not UTF-8"),
    (["simulate", "--params", "{nul}"], "not valid TOML"),
    (["stability", "--params", "{latin}"], "not UTF-8"),
    (["simulate", "{latin}"], "not UTF-8"),
    (["simulate", "{binary}"], "not UTF-8"),
    (["simulate", "--params", "{folder}"], "is a folder"),
    (["resonance", "{folder}"], "is a folder"),
    (["redesign", "--factor-bounds", "abc"], "--factor-bounds"),
    (["redesign", "--factor-bounds", "2,4"], "--factor-bounds"),
    (["redesign", "--gains", "k9", "--place", "12:0.7"], "'k9'"),
    (["redesign", "--gains", "k1", "--place", "12:0.7"], "--place"),
    (["redesign", "--speeds=-300"], "--speeds"),
])
def test_bad_input_one_line_exit_2(argv, needle, bad_files, capsys):
    argv = [a.format(**bad_files) for a in argv]
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and out == ""
    line = one_line(err, needle)
    assert "Traceback" not in err and line.startswith("maglev-ctrl: error:")
    for a in argv:
        if a.startswith(str(bad_files["folder"])):
            assert a in line


def test_unreachable_scheduler_fails_fast(tmp_path, capsys):
    t0 = time.perf_counter()
    rc, out, err = run_cli(["sweep", "--scheduler", "tcp://127.0.0.1:1", "--speeds", "200", "--out",
                            str(tmp_path / "s"), *SWEEP], capsys)
    assert rc == 2 and time.perf_counter() - t0 < 20
    one_line(err, "--scheduler", "tcp://127.0.0.1:1")
    assert not (tmp_path / "s" / "sweep.csv").exists()


# --------------------------------------------------------------------------- exit codes (9.6)
def test_internal_error_has_its_own_exit_status(capsys, monkeypatch):
    from maglev_ctrl.analysis import resonance

    monkeypatch.setattr(resonance, "predict", lambda *a, **k: 1 / 0)
    rc, out, err = run_cli(["resonance"], capsys)
    assert rc == 3
    one_line(err, "internal error", "ZeroDivisionError", "report", "--debug")
    rc, out, err = run_cli(["resonance", "--debug"], capsys)
    assert rc == 3 and "Traceback" in err and "ZeroDivisionError" in err


def test_physically_invalid_run_exits_1(capsys):
    # soft control on a poor track: gap contact (the run finishes, the physics fails)
    rc, out, err = run_cli(["simulate", "--json", *SHORT, "--set", "scenario.irregularity.grade=poor",
                            "--set", "controller.k4=9000", "--set", "scenario.speed_kmh=450"], capsys)
    doc = json.loads(out)
    assert rc == (0 if doc["summary"]["physically_valid"] else 1)


# --------------------------------------------------------------------------- stdout (9.7)
@pytest.mark.parametrize("argv", [
    ["simulate", "--json", *SHORT],
    ["resonance", "--json", "--set", "scenario.n_vehicles=3"],
    ["stability", "--json", "--model", "2d", "--no-disk-margin"],
    ["redesign", "--json", "--place", "12:0.7"],
])
def test_json_stdout_is_one_document(argv, capfd):
    rc = main(argv)
    out = capfd.readouterr().out
    assert rc == 0
    json.loads(out)


@pytest.mark.slow
def test_redesign_json_has_no_solver_banner(capfd):
    rc = main(["redesign", "--json", "--model", "2d", "--gains", "k4,k5"])
    out = capfd.readouterr().out
    assert rc == 0
    json.loads(out)  # IPOPT's banner would break this


def test_quiet_silences_compile_message_and_progress(tmp_path):
    env = dict(os.environ, MAGLEV_CTRL_CACHE=str(tmp_path / "fresh-cache"))
    p = subprocess.run([sys.executable, "-m", "maglev_ctrl.cli", "simulate", "--quiet", "--progress", *SHORT],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "gap_min_m" in p.stdout
    assert not p.stderr.strip(), p.stderr  # a fresh cache: the compile message is silenced too


# --------------------------------------------------------------------------- misleading text (9.8)
@pytest.mark.parametrize("argv, needle", [
    (["resonance", "--modes", "0", "--set", "scenario.n_vehicles=10"], "--modes"),
    (["resonance", "--max-speed-kmh", "-5"], "--max-speed-kmh"),
    (["resonance", "--max-speed-kmh", "nan"], "--max-speed-kmh"),
    (["resonance", "--i-max", "0"], "--i-max"),
])
def test_resonance_rejects_empty_questions(argv, needle, capsys):
    rc, out, err = run_cli(argv, capsys)
    assert rc == 2 and out == ""
    one_line(err, needle)


def test_single_vehicle_has_no_cancellation_line(capsys):
    rc, out, err = run_cli(["resonance"], capsys)
    assert rc == 0 and "cancellation" not in out and "one vehicle" in out
    rc, out, err = run_cli(["resonance", "--set", "scenario.n_vehicles=10"], capsys)
    assert rc == 0 and "L_b / d_v = 2.066" in out


def test_short_measured_profile_is_refused_before_the_run(tmp_path, capsys):
    x = np.linspace(0.0, 20.0, 401)
    cols = "x,vertical_left,vertical_right,lateral_left,lateral_right"
    prof = tmp_path / "short.csv"
    np.savetxt(prof, np.column_stack([x] + [1e-4 * np.sin(x)] * 4), delimiter=",", header=cols, comments="")
    t0 = time.perf_counter()
    rc, out, err = run_cli(["simulate", *SHORT, "--set", f'scenario.irregularity.profile_file="{prof}"'], capsys)
    assert rc == 2 and out == ""
    line = one_line(err, "short.csv", "too short", "[0, 20]")
    assert "x = [-" in line  # the range the run needs, which starts behind the first sensor
    assert time.perf_counter() - t0 < 30


# --------------------------------------------------------------------------- sweeps (9.4)
def sweep_cli(out, *extra):
    return ["sweep", "--out", str(out), *SWEEP, *extra]


@pytest.mark.parametrize("extra, needle", [
    (["--speeds", "200", "--axis", "scenario.irregularity.grad=good"], "scenario.irregularity.grad"),
    (["--speeds", "200", "--axis", "controller.k9=1,2"], "controller.k9"),
    (["--speeds", "200", "--axis", "scenario.irregularity.grade=good,poorr"], "poorr"),
    (["--speeds=-100,200"], "--speeds"),
    (["--speeds", "nan"], "--speeds"),
    (["--speeds", ","], "--speeds"),
    (["--speeds", "200", "--workers", "0"], "--workers"),
    (["--speeds", "200", "--channel", "span1.mid.deflektion"], "span1.mid.deflektion"),
    (["--speeds", "200", "--channel", "span2.mid.deflection"], "span2.mid.deflection"),
    (["--speeds", "200", "--channel", "span1.x0.30.deflection", "--axis",
      "scenario.output.girder_points=[0.5],[0.3]"], "--axis scenario.output.girder_points=[0.5]"),
])
def test_sweep_validated_before_the_first_run(tmp_path, capsys, extra, needle):
    rc, out, err = run_cli(sweep_cli(tmp_path / "s", *extra), capsys)
    assert rc == 2 and out == ""
    one_line(err, needle)
    assert not (tmp_path / "s" / "sweep.csv").exists()


@pytest.fixture(scope="module")
def through(tmp_path_factory):
    """An uninterrupted sweep over two axes values and three speeds (JSON document)."""
    d = tmp_path_factory.mktemp("through")
    import io
    import contextlib

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(sweep_cli(d, "--speeds", "300,150,250", "--axis", "scenario.irregularity.grade=poor,good",
                            "--json", "--quiet"))
    assert rc == 0
    return d, json.loads(buf.getvalue())


def test_sweep_json_numbers_and_sorted_table(through):
    d, doc = through
    meta = json.loads((d / "sweep.json").read_text())
    assert "'currents'" in meta["not_available"]["current_deviation_max_A"]  # the NaN column says why
    rows = doc["rows"]
    assert all(isinstance(r["gap_min_m"], float) and isinstance(r["scenario.speed_kmh"], float) for r in rows)
    keys = [(r["scenario.irregularity.grade"], r["scenario.speed_kmh"]) for r in rows]
    assert keys == sorted(keys) and len(keys) == 6
    df = pd.read_csv(d / "sweep.csv")
    assert list(zip(df["scenario.irregularity.grade"], df["scenario.speed_kmh"])) == keys


def test_resume_with_an_added_axis_is_refused(through, tmp_path, capsys):
    d, _ = through
    before = (d / "sweep.csv").read_text()
    rc, out, err = run_cli(sweep_cli(d, "--speeds", "150", "--axis", "scenario.irregularity.grade=poor,good",
                                     "--axis", "scenario.irregularity.seed=1,2", "--resume"), capsys)
    assert rc == 2
    one_line(err, "--resume", "axes")
    assert (d / "sweep.csv").read_text() == before
    pd.read_csv(d / "sweep.csv")


def test_resume_after_editing_a_params_file_is_refused(tmp_path, capsys):
    from maglev_ctrl.config.params import SECTION_FILES, models_dir

    src = (models_dir() / SECTION_FILES["controller"]).read_text()
    assert "26400.0" in src
    f = tmp_path / "ctrl.toml"
    f.write_text(src)
    out = tmp_path / "s"
    assert main(sweep_cli(out, "--speeds", "200", "--params", str(f), "--quiet")) == 0
    meta_before = (out / "sweep.json").read_text()
    f.write_text(src.replace("26400.0", "30000.0"))
    rc, _, err = run_cli(sweep_cli(out, "--speeds", "200,250", "--params", str(f), "--resume"), capsys)
    assert rc == 2
    one_line(err, "params file ctrl.toml", "sha256")
    assert (out / "sweep.json").read_text() == meta_before  # the old table keeps its own record
    assert len(pd.read_csv(out / "sweep.csv")) == 1


def test_resume_after_a_torn_row_equals_the_uninterrupted_table(through, tmp_path, capsys):
    """A writer killed in the middle of a row leaves at most a line without its newline:
    it is not a row, the resumed table is readable and equals the uninterrupted one."""
    d, doc = through
    part = tmp_path / "part"
    part.mkdir()
    for name in ("sweep.json", MANIFEST):
        (part / name).write_bytes((d / name).read_bytes())
    lines = (d / "sweep.csv").read_text().splitlines(keepends=True)
    (part / "sweep.csv").write_text("".join(lines[:3]) + lines[3][:25])
    rc = main(sweep_cli(part, "--speeds", "300,150,250", "--axis", "scenario.irregularity.grade=poor,good",
                        "--resume", "--quiet"))
    assert rc == 0
    a, b = pd.read_csv(part / "sweep.csv"), pd.read_csv(d / "sweep.csv")
    pd.testing.assert_frame_equal(a.drop(columns="wall_s"), b.drop(columns="wall_s"), rtol=1e-9)


# --------------------------------------------------------------------------- interrupts (9.2)
TRAIN = ["--set", "scenario.model=2d", "--set", "scenario.n_vehicles=4", "--set", "scenario.layout.n_spans=3",
         "--set", "scenario.layout.run_in_m=20.0", "--set", "scenario.layout.run_out_m=20.0"]


def _interrupt_once(out: Path, delay: float):
    p = subprocess.Popen([sys.executable, "-m", "maglev_ctrl.cli", "simulate", "--out", str(out), "--quiet",
                          *TRAIN], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=300)
    return p.returncode, stdout, stderr


@pytest.mark.slow
@pytest.mark.parametrize("attempt", range(4))
def test_sigint_keeps_complete_consistent_files(tmp_path, attempt):
    """SIGINT at a random moment of `simulate --out`: exit 130 (or 0 if the run had ended),
    and whatever is in the folder is complete and of one run: the manifest lists exactly
    the files there, the npz loads, the CSV has the npz's samples, summary.json agrees."""
    random.seed(attempt)
    rc, stdout, stderr = _interrupt_once(tmp_path, random.uniform(1.0, 6.0))
    assert rc in (130, 0), stderr
    assert "Traceback" not in stderr, stderr
    if not (tmp_path / MANIFEST).exists():  # interrupted before the run had finished anything
        assert rc == 130 and not list(tmp_path.glob("result.*"))
        return
    man = json.loads((tmp_path / MANIFEST).read_text())
    assert man["state"] == "complete"
    assert sorted(man["files"]) == sorted(p.name for p in tmp_path.iterdir() if p.name != MANIFEST)
    r = SimulationResult.from_npz(tmp_path / "result.npz")
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert len(pd.read_csv(tmp_path / "result.csv")) == len(r.time) == doc["n_samples"]
    assert doc["complete"] == r.complete and doc["interrupted"] == (not r.complete)
    if not r.complete:
        assert rc == 130 and len(r.time) > 0


@pytest.mark.slow
def test_interrupted_summary_says_how_far_it_got(tmp_path):
    rc, stdout, stderr = _interrupt_once(tmp_path, 4.0)
    if not (tmp_path / "summary.json").exists():
        pytest.skip("interrupted before the run started")
    doc = json.loads((tmp_path / "summary.json").read_text())
    if doc["complete"]:
        pytest.skip("the run had finished before the interrupt")
    r = SimulationResult.from_npz(tmp_path / "result.npz")
    dt = doc["scenario"]["dt_s"] * doc["scenario"]["record_every"]
    assert abs(doc["summary"]["simulated_time_s"] - len(r.time) * dt) <= 2 * dt


# --------------------------------------------------------------------------- stability text (9.9)
def test_mode_labels_identify_one_mode_or_say_mixed(m3):
    from collections import Counter

    from maglev_ctrl.analysis import linear

    osc = [p for p in linear.poles(m3) if p.im > 0]
    n = Counter(p.label for p in osc)
    assert all(c == 1 for lab, c in n.items() if not lab.startswith("mixed")), n
    # the four bogie yaw modes near 6 Hz are four different labels
    yaw = [p.label for p in osc if "yaw" in p.label and p.label.startswith("bogie")]
    assert len(yaw) == 4 and len(set(yaw)) == 4, yaw
    assert n["cabin heave"] == 1 and n["cabin pitch"] == 1


def test_margin_table_explains_redundancy_and_shows_the_single_loop(m2):
    from maglev_ctrl.analysis import linear

    rep = linear.stability_report(m2, margins=True, multiloop=False)
    text = rep.margin_table()
    assert "the other 7 stay closed" in text and "redundancy" in text
    single = [ln for ln in text.splitlines() if ln.startswith("single loop (alone)")]
    assert len(single) == 1
    # the loop alone has the finite, smaller margins the redundancy hides (Ms > 1.1)
    assert rep.single_loop.sensitivity_peak > 1.1 > max(m.sensitivity_peak for m in rep.loops)
    assert rep.to_dict()["single_loop_margins"]["sensitivity_peak"] == pytest.approx(rep.single_loop.sensitivity_peak)


# --------------------------------------------------------------------------- progress (9.10)
def test_progress_with_eta_on_stderr_including_file_writing(tmp_path):
    p = subprocess.run([sys.executable, "-m", "maglev_ctrl.cli", "simulate", "--progress", "--json", "--out",
                        str(tmp_path), *SHORT], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0
    json.loads(p.stdout)  # progress never reaches stdout
    frames = [f for f in p.stderr.replace("\r", "\n").splitlines() if f.strip()]
    sim = [f for f in frames if f.startswith("simulate:")]
    wr = [f for f in frames if f.startswith("writing files:")]
    assert sim and any("100%" in f for f in sim) and "<" in sim[-1]  # elapsed<remaining
    assert any("100%" in f and "time_histories.png" in f for f in wr)


def test_channel_check_knows_exactly_the_channels_a_run_records():
    """The pre-run list of channels (what --channel is checked against) is the list a run
    returns: 2 vehicles, 2 spans, three girder points."""
    from maglev_ctrl.config.load import load_config
    from maglev_ctrl.simulation.prerun import prepare, recorded_channels

    cfg = load_config(None, [], ["scenario.model=\"2d\"", "scenario.layout.run_in_m=10.0",
                                 "scenario.layout.run_out_m=5.0", "scenario.layout.n_spans=2",
                                 "scenario.n_vehicles=2", "scenario.output.girder_points=[0.25, 0.3, 0.5]",
                                 'scenario.output.vehicle_channels=["gaps", "cabin"]'])
    sim = prepare(cfg)
    assert sorted(recorded_channels(sim)) == sorted(sim.run().channels)


def test_interrupted_sweep_keeps_whole_rows_and_resumes(tmp_path, capsys, monkeypatch):
    """Ctrl-C during the second run of a serial sweep: exit 130, the table holds the first
    run only (the partial second run is no row), and --resume completes the table."""
    from maglev_ctrl.simulation.simulate import Simulation

    real_run, calls = Simulation.run, []

    def run_then_interrupt(self, *a, **k):
        res = real_run(self, *a, **k)
        calls.append(1)
        if len(calls) == 2:
            res.complete = False
        return res

    monkeypatch.setattr(Simulation, "run", run_then_interrupt)
    argv = sweep_cli(tmp_path, "--speeds", "150,250,350", "--quiet")
    rc, out, err = run_cli(argv, capsys)
    assert rc == 130 and "interrupted" in err
    assert len(pd.read_csv(tmp_path / "sweep.csv")) == 1
    monkeypatch.setattr(Simulation, "run", real_run)
    rc, out, err = run_cli(argv + ["--resume"], capsys)
    df = pd.read_csv(tmp_path / "sweep.csv")
    assert rc == 0 and list(df["scenario.speed_kmh"]) == [150.0, 250.0, 350.0] and (df["status"] == "ok").all()


def test_library_messages_reach_stderr_one_line_each_and_quiet_silences_info(capsys):
    import logging
    import warnings

    from maglev_ctrl.analysis import resonance

    real, n = resonance.predict, []

    def chatty(*a, **k):
        n.append(1)
        print("*** a solver's banner ***")  # e.g. IPOPT through Python's stdout
        logging.getLogger("maglev_ctrl.codegen").info("compiling something ...")
        warnings.warn(f"a rebuilt cache entry ({len(n)})")  # a new text each time: shown every time
        return real(*a, **k)

    resonance.predict = chatty
    try:
        rc, out, err = run_cli(["resonance", "--json"], capsys)
        assert rc == 0 and json.loads(out)
        assert "maglev-ctrl: compiling something ..." in err and "maglev-ctrl: warning: a rebuilt cache entry" in err
        assert "banner" not in out and "banner" in err  # --json: stdout is the document only
        rc, out, err = run_cli(["resonance", "--json", "--quiet"], capsys)
        assert rc == 0 and "compiling" not in err and "a rebuilt cache entry" in err
    finally:
        resonance.predict = real
    assert logging.getLogger("maglev_ctrl").level == logging.NOTSET  # state restored


def test_every_summary_and_channel_of_a_run_is_in_the_registry(written):
    """One registry: each summary a run reports and each channel it records has its unit
    and meaning there (nothing falls back to an unknown unit)."""
    from maglev_ctrl.simulation.channels import QUANTITIES, SUMMARIES

    doc = json.loads((written / "summary.json").read_text())
    assert set(doc["summary"]) | set(doc["not_available"]) <= set(SUMMARIES)
    r = SimulationResult.from_npz(written / "result.npz")
    assert all(n.rsplit(".", 1)[-1] in QUANTITIES for n in r.channels)
    assert "-" not in set(r.units.values())


def test_program_ignores_sigint_once_its_command_has_returned():
    """Called as the program (no argv), ``main`` ignores SIGINT after the command returned
    (an interrupt during the interpreter's shutdown would turn exit 0 into a death by the
    signal, -2); called with an argv (a notebook, a test) it leaves the handler alone."""
    code = ("import signal, sys\nfrom maglev_ctrl import cli\n"
            "before = signal.getsignal(signal.SIGINT)\n"
            "rc_lib = cli.main(['resonance', '--quiet'])\n"
            "kept = signal.getsignal(signal.SIGINT) is before\n"
            "sys.argv = ['maglev-ctrl', 'resonance', '--quiet']\n"
            "rc = cli.main()\n"
            "print(rc_lib, kept, rc, signal.getsignal(signal.SIGINT) == signal.SIG_IGN)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-4:] == ["0", "True", "0", "True"], out.stdout

"""The compiled-code cache: damaged entries are rebuilt (never loaded), concurrent builds
happen once, a failing compiler falls back to CasADi's virtual machine.

The test function is small but its library is larger than 170000 bytes (a 200 x 120
constant matrix), so the truncation lengths reported for the simulation libraries
(1000, 4096, 170000 bytes) all cut it short; it compiles in well under a second.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from maglev_ctrl.simulation import codegen, csplit

ROOT = Path(__file__).resolve().parents[1]
NAME = "cache_test_fun"

# the same definition runs in this process and in the child processes
FUN_SRC = textwrap.dedent("""
    import casadi as ca
    import numpy as np

    def make_fun():
        x = ca.MX.sym("x", 120)
        M = np.random.default_rng(0).normal(size=(200, 120))
        return ca.Function("cache_test_fun", [x], [ca.mtimes(ca.DM(M), ca.sin(x))])

    X_TEST = np.linspace(-1.0, 2.0, 120)
""")
_ns: dict = {}
exec(FUN_SRC, _ns)
make_fun, X_TEST = _ns["make_fun"], _ns["X_TEST"]

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on this machine")


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(d))
    monkeypatch.delenv("MAGLEV_CTRL_NO_COMPILE", raising=False)
    monkeypatch.setenv("CC", "gcc")
    return d


def _values(f) -> np.ndarray:
    return np.asarray(f(X_TEST)).ravel()


def _meta(cache: Path) -> dict:
    return json.loads((cache / f"{NAME}.json").read_text())


def _compile_recording(fun):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = codegen.compiled(fun, NAME, "cache test")
    return out, [w for w in caught if issubclass(w.category, codegen.CompileWarning)]


def _replace_with(path: Path, data: bytes) -> None:
    """Damage a cache file the way a crash does, but through a new inode: this test
    process has the intact library mapped, and rewriting a mapped file in place would
    crash the test itself."""
    tmp = path.with_name(path.name + ".damaged")
    tmp.write_bytes(data)
    os.replace(tmp, path)


@needs_cc
def test_entry_is_built_once_and_verified(cache):
    fun = make_fun()
    f, warns = _compile_recording(fun)
    assert not warns and f.is_a("External")
    np.testing.assert_allclose(_values(f), _values(fun), rtol=1e-13, atol=1e-13)
    so = cache / f"{NAME}.so"
    meta = _meta(cache)
    assert meta["library_size"] == so.stat().st_size > 170000
    assert meta["builds"] == 1 and len(meta["source_sha256"]) == 64 and meta["compiler"]
    assert codegen.verify_entry(NAME) is None
    mtime = so.stat().st_mtime_ns
    f2, warns = _compile_recording(fun)
    assert not warns and so.stat().st_mtime_ns == mtime and _meta(cache)["builds"] == 1


@needs_cc
def test_native_library_is_named_after_its_processor_target(cache, monkeypatch):
    """``native=True`` compiles with -march=native under ``<name>_n<tag>``, the tag a hash of
    the target the compiler resolves here (the same in a second call); the values agree
    with the portable build's to rounding, and with ``fused=False`` (``<name>_u<tag>``)
    bit for bit; ``MAGLEV_CTRL_NATIVE=0`` builds the portable library under the plain
    name."""
    tag = codegen.native_tag("gcc")
    assert tag is not None and len(tag) == 10 and tag == codegen.native_tag("gcc")
    fun = make_fun()
    fast = codegen.compiled(fun, NAME, "cache test", native=True)
    meta = json.loads((cache / f"{NAME}_n{tag}.json").read_text())
    assert codegen.NATIVE_FLAG in meta["cflags"] and codegen.verify_entry(f"{NAME}_n{tag}") is None
    unfused = codegen.request(fun, NAME, "cache test", native=True, fused=False).result()
    meta = json.loads((cache / f"{NAME}_u{tag}.json").read_text())
    assert {codegen.NATIVE_FLAG, codegen.UNFUSED_FLAG} <= set(meta["cflags"])
    monkeypatch.setenv("MAGLEV_CTRL_NATIVE", "0")
    assert codegen.native_tag("gcc") is None
    plain = codegen.compiled(fun, NAME, "cache test", native=True)
    assert codegen.NATIVE_FLAG not in _meta(cache)["cflags"]
    np.testing.assert_allclose(_values(fast), _values(plain), rtol=1e-13, atol=1e-13 * np.abs(_values(plain)).max())
    assert np.array_equal(_values(unfused), _values(plain))  # unfused: the portable numbers bit for bit


def test_native_tag_is_none_for_a_compiler_that_rejects_the_option(tmp_path):
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho \"error: unknown option $1\" >&2\nexit 1\n")
    fake.chmod(0o755)
    assert codegen.native_tag(str(fake)) is None


@needs_cc
@pytest.mark.parametrize("damage", ["truncate 1000", "truncate 4096", "truncate 170000", "flip one byte"])
def test_damaged_library_is_rebuilt_with_one_warning(cache, damage):
    fun = make_fun()
    codegen.compiled(fun, NAME)
    so = cache / f"{NAME}.so"
    data = so.read_bytes()
    if damage.startswith("truncate"):
        bad = data[: int(damage.split()[1])]
    else:
        k = len(data) // 2
        bad = data[:k] + bytes([data[k] ^ 0xFF]) + data[k + 1:]
    _replace_with(so, bad)
    assert codegen.verify_entry(NAME) is not None
    f, warns = _compile_recording(fun)
    assert len(warns) == 1 and "rebuilding" in str(warns[0].message) and so.name in str(warns[0].message)
    assert _meta(cache)["builds"] == 2 and codegen.verify_entry(NAME) is None
    assert so.read_bytes() == data  # the same compiler on the same source gives the same library
    np.testing.assert_allclose(_values(f), _values(fun), rtol=1e-13, atol=1e-13)


@needs_cc
def test_entry_built_with_other_unit_options_is_rebuilt(cache, monkeypatch):
    """An entry whose metadata records other options for the split units than this
    version gives them (here: the loop units' vectoriser cost model of the version
    before) is rebuilt, with one warning that says why, and then records these.  (The
    test's function is split at any length; a library compiled whole records none.)"""
    if (os.cpu_count() or 1) < 2:
        pytest.skip("a file is split only on a machine of two cores or more")
    monkeypatch.setattr(codegen, "split_source", lambda text, parts: csplit.split_source(text, parts, min_lines=10))
    x = ca.SX.sym("x", 120)
    shape = ca.Function("shape", [x], [ca.sin(x) * ca.cos(2 * x) + x ** 2], {"never_inline": True})
    X = ca.MX.sym("X", 120)  # loop code around a straight-line function: two kinds of unit
    fun = ca.Function(NAME, [X], [shape(X) + 3.0 * ca.cos(X)])
    codegen.compiled(fun, NAME)
    assert _meta(cache)["loop_units_cflags"] is not None  # compiled as a split file
    assert _meta(cache)["unit_options"] == codegen.unit_options() and codegen.verify_entry(NAME) is None
    monkeypatch.setattr(codegen, "LOOP_FLAGS", tuple(w.replace("=cheap", "=very-cheap") for w in codegen.LOOP_FLAGS))
    assert "-fvect-cost-model=very-cheap" in codegen.unit_options()["loops"]
    assert "other options" in codegen.verify_entry(NAME)
    f, warns = _compile_recording(fun)
    assert len(warns) == 1 and "out of date" in str(warns[0].message) and "rebuilding" in str(warns[0].message)
    assert _meta(cache)["builds"] == 2 and _meta(cache)["unit_options"] == codegen.unit_options()
    assert codegen.verify_entry(NAME) is None
    np.testing.assert_allclose(_values(f), _values(fun), rtol=1e-13, atol=1e-13)


@needs_cc
def test_missing_metadata_is_rebuilt(cache):
    fun = make_fun()
    codegen.compiled(fun, NAME)
    (cache / f"{NAME}.json").unlink()
    f, warns = _compile_recording(fun)
    assert len(warns) == 1 and "no metadata" in str(warns[0].message)
    assert codegen.verify_entry(NAME) is None
    np.testing.assert_allclose(_values(f), _values(fun), rtol=1e-13, atol=1e-13)


def _child(cache: Path, cc: str, ready: Path | None = None, others: tuple[Path, ...] = ()) -> subprocess.Popen:
    """A process that builds or loads the test function; with ``ready``/``others`` it
    first waits until every other child is ready too (so that they ask at once)."""
    code = FUN_SRC + textwrap.dedent(f"""
        import pathlib, time
        from maglev_ctrl.simulation import codegen
        fun = make_fun()
        if {str(ready) if ready else None!r}:
            pathlib.Path({str(ready)!r}).touch()
            while not all(pathlib.Path(o).exists() for o in {[str(o) for o in others]!r}):
                time.sleep(0.005)
        f = codegen.compiled(fun, {NAME!r})
        print(f.is_a("External"), repr(float(np.sum(np.asarray(f(X_TEST))))))
    """)
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "MAGLEV_CTRL_CACHE": str(cache), "CC": cc, "PYTHONPATH": path}
    env.pop("MAGLEV_CTRL_NO_COMPILE", None)
    return subprocess.Popen([sys.executable, "-c", code], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@needs_cc
def test_truncated_library_does_not_crash_a_new_process(cache):
    """The reported failure: a fresh process meeting a truncated library died with SIGBUS
    (exit 135, nothing on stderr).  Now it warns once, rebuilds and runs."""
    fun = make_fun()
    codegen.compiled(fun, NAME)
    so = cache / f"{NAME}.so"
    _replace_with(so, so.read_bytes()[:4096])
    p = _child(cache, "gcc")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert out.split()[0] == "True"
    assert float(out.split()[1]) == pytest.approx(float(np.sum(_values(fun))), rel=1e-12)
    assert err.count("CompileWarning") == 1 and "rebuilding" in err


@needs_cc
def test_two_processes_at_once_compile_once(cache, tmp_path):
    """Two processes needing the same missing entry at the same moment: the compiler runs
    once (a wrapper around gcc counts its shared-library builds and takes 1 s more, so
    the two would overlap without the lock); both load the library."""
    count = tmp_path / "builds.txt"
    wrapper = tmp_path / "cc-counting"
    wrapper.write_text(f'#!/bin/sh\ncase " $* " in *" -shared "*) echo $$ >> "{count}"; sleep 1;; esac\n'
                       f'exec "{shutil.which("gcc")}" "$@"\n')
    wrapper.chmod(0o755)
    cache.mkdir(parents=True)
    ready = [tmp_path / f"ready{i}" for i in range(2)]
    procs = [_child(cache, str(wrapper), ready[i], tuple(ready)) for i in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert out.split()[0] == "True", out
    assert outs[0][0] == outs[1][0]
    assert len(count.read_text().split()) == 1
    assert _meta(cache)["builds"] == 1


def test_failing_compiler_falls_back_to_the_virtual_machine(cache, monkeypatch):
    """CC=false: compilation fails; one warning, the CasADi VM function is returned and
    nothing is left in the cache."""
    if shutil.which("false") is None:
        pytest.skip("no 'false' command")
    monkeypatch.setenv("CC", "false")
    fun = make_fun()
    f, warns = _compile_recording(fun)
    assert len(warns) == 1 and "virtual machine" in str(warns[0].message)
    assert f is fun
    assert not list(cache.glob("*.so")) and not list(cache.glob("*.json"))
    np.testing.assert_allclose(_values(f), _values(fun), rtol=0, atol=0)


def test_compilation_switched_off_gives_the_function_without_warning(cache, monkeypatch):
    monkeypatch.setenv("MAGLEV_CTRL_NO_COMPILE", "1")
    fun = make_fun()
    f, warns = _compile_recording(fun)
    assert f is fun and not warns and codegen.compiler_available() is None


def test_no_compiler_found_warns_once(cache, monkeypatch):
    monkeypatch.setattr(codegen, "compiler_available", lambda: None)
    fun = make_fun()
    f, warns = _compile_recording(fun)
    assert f is fun and len(warns) == 1 and "no C compiler" in str(warns[0].message)


def test_unusable_cache_folder_falls_back_with_one_warning(tmp_path, monkeypatch):
    """A cache path that cannot be a folder (here: below a regular file)."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("MAGLEV_CTRL_CACHE", str(blocker / "cache"))
    monkeypatch.delenv("MAGLEV_CTRL_NO_COMPILE", raising=False)
    fun = make_fun()
    f, warns = _compile_recording(fun)
    assert f is fun and len(warns) == 1 and "virtual machine" in str(warns[0].message)


# ------------------------------------------------------------------ libraries built side by side
def _second_fun(name: str):
    import casadi as ca

    y = ca.MX.sym("y", 50)
    M = np.random.default_rng(1).normal(size=(80, 50))
    return ca.Function(name, [y], [ca.mtimes(ca.DM(M), ca.cos(y))])


def _wrapper(tmp_path: Path, log: Path, refuse: str = "", delay_s: float = 1.0) -> Path:
    """A compiler that logs the start and end time of every shared-library build, takes
    ``delay_s`` more than gcc (so that builds one after another cannot overlap) and fails
    on a source whose name contains ``refuse``."""
    w = tmp_path / "cc-timing"
    fail = f'case "$*" in *"{refuse}"*) echo "error: refused by the test compiler" >&2; exit 1;; esac\n' if refuse else ""
    w.write_text("#!/bin/sh\n" + fail +
                 f'case " $* " in *" -shared "*) echo "start $(date +%s.%N)" >> "{log}"; sleep {delay_s};; esac\n'
                 f'"{shutil.which("gcc")}" "$@"; rc=$?\n'
                 f'case " $* " in *" -shared "*) echo "end $(date +%s.%N)" >> "{log}";; esac\n'
                 'exit $rc\n')
    w.chmod(0o755)
    return w


@needs_cc
def test_two_requests_compile_side_by_side_and_both_load(cache, tmp_path, monkeypatch):
    """Two libraries requested one after the other: both compilers run at once (each
    build starts before the other ends), both entries are verified and loaded, and their
    values are the virtual machine's."""
    log = tmp_path / "builds.log"
    monkeypatch.setenv("CC", str(_wrapper(tmp_path, log)))
    fun, fun2 = make_fun(), _second_fun("cache_test_fun2")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b1 = codegen.request(fun, NAME, "first")
        b2 = codegen.request(fun2, "cache_test_fun2", "second")
        assert codegen.request(fun, NAME) is b1  # a request of the same entry joins the build
        f2, f1 = b2.result(), b1.result()
    assert not [w for w in caught if issubclass(w.category, codegen.CompileWarning)]
    assert f1.is_a("External") and f2.is_a("External")
    events = [ln.split() for ln in log.read_text().splitlines()]
    starts = sorted(float(t) for k, t in events if k == "start")
    ends = sorted(float(t) for k, t in events if k == "end")
    assert len(starts) == len(ends) == 2
    assert starts[1] < ends[0]  # the second build started before the first one ended
    for name in (NAME, "cache_test_fun2"):
        assert codegen.verify_entry(name) is None
        assert json.loads((cache / f"{name}.json").read_text())["builds"] == 1
    np.testing.assert_allclose(_values(f1), _values(fun), rtol=1e-13, atol=1e-13)
    y = np.linspace(0.0, 1.0, 50)
    np.testing.assert_allclose(np.asarray(f2(y)).ravel(), np.asarray(fun2(y)).ravel(), rtol=1e-13, atol=1e-13)
    assert codegen.compiled(fun, NAME).is_a("External") and log.read_text().count("start") == 2


@needs_cc
def test_one_failing_compile_falls_back_while_the_other_loads(cache, tmp_path, monkeypatch):
    """Of two libraries requested together, the one the compiler refuses falls back to the
    virtual machine with one warning naming it; the other is built and loaded."""
    log = tmp_path / "builds.log"
    monkeypatch.setenv("CC", str(_wrapper(tmp_path, log, refuse="cache_test_fail")))
    fun, bad = make_fun(), _second_fun("cache_test_fail")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b_bad, b_good = codegen.request(bad, "cache_test_fail"), codegen.request(fun, NAME)
        f_bad, f_good = b_bad.result(), b_good.result()
    warns = [str(w.message) for w in caught if issubclass(w.category, codegen.CompileWarning)]
    assert len(warns) == 1 and "cache_test_fail" in warns[0] and "virtual machine" in warns[0]
    assert "refused by the test compiler" in warns[0]
    assert f_bad is bad and f_good.is_a("External") and codegen.verify_entry(NAME) is None
    assert not (cache / "cache_test_fail.so").exists() and not (cache / "cache_test_fail.json").exists()
    np.testing.assert_allclose(_values(f_good), _values(fun), rtol=1e-13, atol=1e-13)
    assert b_bad.result() is bad  # the outcome is kept; its warning was given once


@needs_cc
def test_a_process_waiting_on_the_lock_gets_the_entry_built_in_the_background(cache, tmp_path, monkeypatch):
    """This process builds the entry in a background thread (a compiler 4 s slower than
    gcc, holding the entry's lock); a second process asking for it meanwhile (before the
    compiler ends) waits on the lock, finds the verified entry and loads it without
    compiling."""
    log = tmp_path / "builds.log"
    wrapper = _wrapper(tmp_path, log, delay_s=4.0)
    monkeypatch.setenv("CC", str(wrapper))
    cache.mkdir(parents=True)
    fun = make_fun()
    build = codegen.request(fun, NAME)
    deadline = time.monotonic() + 60
    while not log.exists() and time.monotonic() < deadline:  # the compiler runs: the lock is held
        time.sleep(0.01)
    asked = tmp_path / "child-asks"
    p = _child(cache, str(wrapper), asked)  # touches `asked` just before its request
    out, err = p.communicate(timeout=120)
    f = build.result()
    end = next(float(t) for k, t in (ln.split() for ln in log.read_text().splitlines()) if k == "end")
    assert asked.stat().st_mtime < end  # it asked while the build held the lock
    assert p.returncode == 0, err
    assert out.split()[0] == "True" and "CompileWarning" not in err
    assert float(out.split()[1]) == pytest.approx(float(np.sum(_values(fun))), rel=1e-12)
    assert log.read_text().count("start") == 1 and _meta(cache)["builds"] == 1
    assert f.is_a("External")


@needs_cc
def test_meanwhile_requests_start_once_the_first_compiler_runs(cache, tmp_path, monkeypatch):
    """``meanwhile(start)``: the library waited for in the block starts compiling first,
    then ``start`` requests the other one, whose build overlaps it, and the ``idle`` work
    follows it in the wait; with every entry cached nothing waits, ``start`` is called at
    the end of the block, once, and the ``idle`` work not at all."""
    log = tmp_path / "builds.log"
    monkeypatch.setenv("CC", str(_wrapper(tmp_path, log)))
    fun, fun2 = make_fun(), _second_fun("cache_test_fun2")
    calls = []

    def start():
        calls.append((time.time(), codegen.request(fun2, "cache_test_fun2")))

    idle = []
    with codegen.meanwhile(start, idle=(lambda: idle.append(len(calls)),)):
        f = codegen.compiled(fun, NAME)
        assert len(calls) == 1 and idle == [1]  # called while waiting for the compiler, idle after start
    assert len(calls) == 1 and f.is_a("External") and calls[0][1].result().is_a("External")
    events = [(k, float(t)) for k, t in (ln.split() for ln in log.read_text().splitlines())]
    assert [k for k, _ in events] == ["start", "start", "end", "end"]  # two builds, overlapping
    assert calls[0][0] < events[2][1]  # requested from within the wait, before the first build ended

    with codegen.meanwhile(start, idle=(lambda: idle.append(len(calls)),)):  # both cached: nothing waits
        assert codegen.compiled(fun, NAME).is_a("External")
        assert len(calls) == 1
    assert len(calls) == 2 and calls[1][1].result().is_a("External") and idle == [1]  # idle: not called
    assert log.read_text().count("start") == 2
    assert _meta(cache)["builds"] == 1 and json.loads((cache / "cache_test_fun2.json").read_text())["builds"] == 1


@needs_cc
@pytest.mark.slow
def test_first_run_compiles_its_libraries_side_by_side(cache):
    """The base case with an empty cache, in a fresh process (this one may hold the compiled
    kernel from an earlier test): the ground recursion and the irregularity evaluators
    compile while the coupled kernel compiles (their compile intervals, from the log,
    overlap the kernel's), every entry is verified afterwards, and the result's ``build_s``
    holds the compiles (the run after set-up compiles nothing)."""
    code = textwrap.dedent("""
        import json, logging, sys, time, warnings
        from maglev_ctrl import Simulation, load_scenario
        from maglev_ctrl.simulation import codegen
        events = []
        class Keep(logging.Handler):
            def emit(self, record):
                events.append((record.created, record.getMessage()))
        log = logging.getLogger("maglev_ctrl.codegen")
        log.setLevel(logging.INFO)
        log.addHandler(Keep())
        with warnings.catch_warnings():
            warnings.simplefilter("error", codegen.CompileWarning)
            res = Simulation(load_scenario()).run()
        print(json.dumps({"events": events, "t_end": time.time(), "run_s": res.timing["run_s"]}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ),
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    began, ended = {}, {}
    for created, msg in doc["events"]:
        if msg.startswith("compiling "):
            began[msg[len("compiling "):].split(" with ")[0]] = created
        elif msg.startswith("compiled "):
            ended[msg.split()[1]] = created
    entries = sorted(p.stem for p in cache.glob("*.so"))
    assert len(began) == len(ended) == len(entries) == 4, (began, entries)
    assert all(codegen.verify_entry(e) is None for e in entries)
    kernel = next(k for k in began if "vehicle" in k)
    kernel_end = next(t for n, t in ended.items() if not n.startswith(("maglev_ground", "maglev_hermite")))
    assert all(t < kernel_end for k, t in began.items() if k != kernel)  # all started before the kernel ended
    assert max(ended.values()) <= doc["t_end"] - doc["run_s"]  # every compile ended within the set-up

"""A generated C file cut into translation units: the units compiled side by side and
linked compute what the whole file computes, bit for bit; straight-line and loop functions
go to units of their own kind, a constant array only where it is read; a file of another
layout is left whole (None)."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

import re

from maglev_ctrl.simulation.codegen import LONG_FUNCTION, LOOP_FLAGS, STRAIGHT_FLAGS, unit_flags
from maglev_ctrl.simulation.csplit import split_source

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc on this machine")


def _function() -> ca.Function:
    """An MX function calling three SX functions of different sizes (each its own C
    function in the generated file), one of them twice."""
    rng = np.random.default_rng(3)
    x = ca.SX.sym("x", 40)
    subs = []
    for k, n in enumerate((15, 10, 5)):
        M = rng.normal(size=(40, 40))
        y = x
        for _ in range(n // 5):
            y = ca.sin(ca.mtimes(ca.DM(M), y) / 40.0) + ca.cos(y) * 0.5
        subs.append(ca.Function(f"sub{k}", [x], [y], {"never_inline": True}))
    X = ca.MX.sym("X", 40)
    out = subs[0](subs[1](X)) + subs[2](X) + subs[1](2 * X)
    # MX code around them: a product with a constant matrix (a constant array, loops)
    glue = ca.Function("glue", [X], [ca.mtimes(ca.DM(rng.normal(size=(40, 40))), ca.sin(X))], {"never_inline": True})
    return ca.Function("split_test", [X], [out + glue(X)])


@needs_cc
def test_units_compute_the_whole_file_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fun = _function()
    fun.generate("whole.c")
    text = (tmp_path / "whole.c").read_text()
    units = split_source(text, 3, min_lines=10)
    assert units is not None and len(units) >= 2
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", "whole.so", "whole.c", "-lm"], check=True)
    objects = []
    for k, unit in enumerate(units):
        (tmp_path / f"u{k}.c").write_text(unit.text)
        subprocess.run(["gcc", "-O2", "-fPIC", "-c", "-o", f"u{k}.o", f"u{k}.c"], check=True)
        objects.append(f"u{k}.o")
    subprocess.run(["gcc", "-shared", "-o", "split.so", *objects, "-lm"], check=True)
    whole = ca.external("split_test", str(tmp_path / "whole.so"))
    split = ca.external("split_test", str(tmp_path / "split.so"))
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=40) * 3.0
        a, b, ref = np.asarray(whole(x)), np.asarray(split(x)), np.asarray(fun(x))
        assert np.array_equal(a, b)  # the same code in other units: the same bits
        assert np.allclose(a, ref, rtol=1e-12, atol=1e-12)  # and it is the function


def test_other_layouts_stay_whole(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _function().generate("f.c")
    text = (tmp_path / "f.c").read_text()
    assert split_source(text, 1, min_lines=10) is None  # one unit asked for
    assert split_source(text, 3, min_lines=10**6) is None  # no function long enough to gain
    assert split_source("int main(void) { return 0; }\n", 3, min_lines=1) is None  # no generated function
    first = text.index("static int casadi_f")
    cut = text[:first] + text[first:].split("\n}\n")[0]  # the first function never closes
    assert split_source(cut, 3, min_lines=1) is None
    no_interface = text[:text.index("CASADI_SYMBOL_EXPORT int split_test(")]
    assert split_source(no_interface, 3, min_lines=10) is None


def _bodies(unit_text: str) -> dict[str, str]:
    """The generated functions defined in a unit: name -> body."""
    return dict(re.findall(r"^int (casadi_f\d+)\([^\n]*\) \{\n(.*?)\n\}$", unit_text, re.M | re.S))


def test_units_keep_straight_line_and_loop_code_apart(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _function().generate("f.c")
    text = (tmp_path / "f.c").read_text()
    units = split_source(text, 3, min_lines=10)
    assert units is not None and {u.loops for u in units} == {True, False}
    seen = []
    for unit in units:
        bodies = _bodies(unit.text)
        seen += list(bodies)
        for name, body in bodies.items():
            has_loop = any(ln.lstrip().startswith("for (") for ln in body.split("\n"))
            assert has_loop == unit.loops, f"{name}: {'loop' if has_loop else 'straight-line'} code in a unit of " \
                                           f"the other kind"
        # a constant array is defined exactly where a function of the unit reads it
        defined = set(re.findall(r"^static const casadi_real (casadi_c\d+)\[", unit.text, re.M))
        used = {c for body in bodies.values() for c in re.findall(r"\b(casadi_c\d+)\b", body)}
        assert defined == used
    assert sorted(seen) == sorted(re.findall(r"^static int (casadi_f\d+)\(", text, re.M))  # every function, once
    assert re.search(r"^static const casadi_real casadi_c\d+\[", text, re.M)  # the file has a constant array


@needs_cc
def test_loop_units_with_their_lighter_options_compute_the_function(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fun = _function()
    fun.generate("f.c")
    units = split_source((tmp_path / "f.c").read_text(), 3, min_lines=10)
    # straight-line code: the library's options (a long function: the value numbering's
    # shorter alias walk after them)
    assert unit_flags("gcc", ["-O2", "-march=x"], False) == ["-O2", "-march=x"]
    assert unit_flags("gcc", ["-O2", "-march=x"], False, LONG_FUNCTION) in (["-O2", "-march=x"],
                                                                            ["-O2", "-march=x", *STRAIGHT_FLAGS])
    assert unit_flags("gcc", ["-O1"], True) == ["-O1"]  # a library not built at -O2 keeps its options
    # loop code: the lighter options in place of -O2 where gcc takes them, the processor's kept
    assert unit_flags("gcc", ["-O2", "-march=x"], True) in (["-O2", "-march=x"], [*LOOP_FLAGS, "-march=x"])
    objects = []
    for k, unit in enumerate(units):
        (tmp_path / f"u{k}.c").write_text(unit.text)
        flags = unit_flags("gcc", ["-O2"], unit.loops, LONG_FUNCTION)  # LOOP_FLAGS, STRAIGHT_FLAGS where gcc takes them
        subprocess.run(["gcc", *flags, "-fPIC", "-c", "-o", f"u{k}.o", f"u{k}.c"], check=True)
        objects.append(f"u{k}.o")
    subprocess.run(["gcc", "-shared", "-o", "split.so", *objects, "-lm"], check=True)
    split = ca.external("split_test", str(tmp_path / "split.so"))
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=40) * 3.0
        assert np.allclose(np.asarray(split(x)), np.asarray(fun(x)), rtol=1e-12, atol=1e-12)

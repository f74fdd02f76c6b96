"""A generated C file cut into translation units: the units compiled side by side and
linked compute what the whole file computes, bit for bit; a file of another layout is left
whole (None)."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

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
    return ca.Function("split_test", [X], [out])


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
        (tmp_path / f"u{k}.c").write_text(unit)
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

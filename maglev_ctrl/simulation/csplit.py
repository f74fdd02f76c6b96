"""A CasADi-generated C file cut into translation units that compile side by side.

gcc compiles one translation unit on one core, and the generated coupled step is one file
whose time goes into a few long straight-line functions (for one vehicle on a 2-unit
window of 60 modes: ``vehicle_kinematics`` 6.7 thousand lines, the vehicle's rates 2.8
thousand). :func:`split_source` moves whole functions into further
units so that each core compiles a share; the code of every function is unchanged (its
``static`` dropped so that the units can call each other), so with the same options the
library computes the same numbers bit for bit (no ``-ffast-math``: gcc does not
reassociate floating point, and no function of that size was inlined before).

The units are of two kinds (:class:`Unit`): those holding **straight-line** functions
(CasADi's SX code: one long basic block of scalar operations, where the optimiser's time
buys the speed of the vehicle's right-hand side) and those holding the functions with
**loops** (the MX glue around them: copies, slices, small dense products, calls), which
the caller may compile with lighter options.  The glue of a coupled kernel was the part
whose compile time grew with the number of vehicle slots: for the 16-slot kernel of a
train over 10 spans (then 17 step functions, one per number of occupied slots, now six)
it took 14.7 s of gcc's ``-O2`` time against 5.8 s for the vehicle functions (``-O1`` with
the very cheap loop vectoriser: 4.7 s, and the kernel as fast within 2 %).  Each unit's share is its
lines weighted by :data:`LOOP_WEIGHT` for a loop function.  A large constant array (the
spline coefficients of tabulated modes) goes only into the units whose functions read it.

The layout it relies on is CasADi's (3.6 to 3.8): a prelude (macros, helper functions,
sparsity constants), then ``static int casadi_fN(...) {`` definitions each closed by a
``}`` alone on a line, then the exported interface. Anything else - no such functions,
a function that does not close, a helper it does not recognise - gives ``None``, and
the caller compiles the file whole as before.
"""

from __future__ import annotations

import re
from typing import NamedTuple

__all__ = ["split_source", "Unit", "LOOP_WEIGHT"]

LOOP_WEIGHT = 0.8  # compile time of a line of loop code (lighter options) against a straight-line one

_FUNCTION = re.compile(r"^static int (casadi_f\d+)\((.*)\) \{$")
_HELPER = re.compile(r"^(casadi_real|casadi_int|void|int) (casadi_\w+)\(")
_CONSTANT = re.compile(r"^static const casadi_real (casadi_c\d+)\[")


class Unit(NamedTuple):
    """One translation unit: its C text, whether it holds the functions with loops (the
    caller's lighter options) rather than the straight-line ones, and the lines of its
    longest function."""
    text: str
    loops: bool
    longest: int = 0


def _functions(lines: list[str], start: int) -> list[tuple[int, int, str, str]] | None:
    """(first line, line after the closing brace, name, parameters) of each generated
    function from ``start`` on, up to the first line that is neither one nor blank or a
    comment; None if a function does not close."""
    out, i = [], start
    while i < len(lines):
        m = _FUNCTION.match(lines[i])
        if m is None:
            if lines[i].strip() == "" or lines[i].startswith("/*"):
                i += 1
                continue
            break
        try:
            end = lines.index("}", i) + 1
        except ValueError:
            return None
        out.append((i, end, m.group(1), m.group(2)))
        i = end
    return out


def _private_prelude(prelude: list[str]) -> list[str] | None:
    """The prelude for a further unit: helper functions made ``static`` (each unit its own
    copy) and the exported definitions (the library's version and sizes) left out, as the
    first unit defines them; None on a definition it cannot delimit."""
    out, i = [], 0
    while i < len(prelude):
        ln = prelude[i]
        if ln.startswith("CASADI_SYMBOL_EXPORT"):
            if "{" in ln and not ln.rstrip().endswith("}"):
                try:
                    i = prelude.index("}", i) + 1
                except ValueError:
                    return None
            else:
                i += 1
            continue
        out.append(("static " + ln) if _HELPER.match(ln) else ln)
        i += 1
    return out


def _without_unused_constants(prelude: list[str], body: str) -> list[str]:
    """``prelude`` without the constant arrays (``static const casadi_real casadi_cN[...]``,
    up to the line that closes the initialiser) that ``body`` does not name."""
    out, i = [], 0
    while i < len(prelude):
        m = _CONSTANT.match(prelude[i])
        if m is None:
            out.append(prelude[i])
            i += 1
            continue
        end = next((j for j in range(i, len(prelude)) if prelude[j].rstrip().endswith(";")), len(prelude) - 1) + 1
        if re.search(rf"\b{m.group(1)}\b", body):
            out += prelude[i:end]
        i = end
    return out


def _shares(funcs: list[tuple[int, int, str, str]], loops: list[bool], parts: int) -> tuple[list[bool], list[int]]:
    """The kinds of the units (unit 0, which keeps the prelude and the interface, holds
    loop code) and each function's unit: the units of each kind in proportion to the
    kind's weighted lines, every function to the least loaded unit of its kind, longest
    first."""
    weight = [(e - b) * (LOOP_WEIGHT if lp else 1.0) for (b, e, _, _), lp in zip(funcs, loops)]
    w_straight = sum(w for w, lp in zip(weight, loops) if not lp)
    w_total = sum(weight)
    n_straight = 0 if w_straight == 0 else max(1, min(parts - 1, round(parts * w_straight / w_total)))
    kinds = [True] * (parts - n_straight) + [False] * n_straight
    load, home = [0.0] * parts, [0] * len(funcs)
    for k in sorted(range(len(funcs)), key=lambda k: -weight[k]):
        u = min((u for u in range(parts) if kinds[u] == loops[k]), key=lambda u: load[u])
        home[k], load[u] = u, load[u] + weight[k]
    return kinds, home


def split_source(text: str, parts: int, min_lines: int = 2000) -> list[Unit] | None:
    """``text`` (one generated C file) as ``parts`` translation units or fewer
    (:class:`Unit`): the first holds the prelude, loop functions and the exported
    interface; each function goes to a unit of its kind (see the module text).  Every unit
    declares every generated function.  None when the file is too small to gain (its
    longest function under ``min_lines``) or its layout is not the expected one."""
    lines = text.split("\n")
    first = next((i for i, ln in enumerate(lines) if _FUNCTION.match(ln)), None)
    if first is None or parts < 2:
        return None
    funcs = _functions(lines, first)
    if not funcs:
        return None
    tail = funcs[-1][1]
    if not any(ln.startswith("CASADI_SYMBOL_EXPORT") for ln in lines[tail:]):
        return None
    if max(e - b for b, e, _, _ in funcs) < min_lines:
        return None
    loops = [any(ln.lstrip().startswith("for (") for ln in lines[b + 1:e]) for b, e, _, _ in funcs]
    kinds, home = _shares(funcs, loops, parts)
    prelude = lines[:first]
    other_prelude = _private_prelude(prelude)
    if other_prelude is None:
        return None
    decls = [f"int {name}({params});" for _, _, name, params in funcs]
    units = []
    for u in range(parts):
        body, longest = [], 0
        for k, (begin, end, name, _) in enumerate(funcs):
            if home[k] == u:
                body += [lines[begin][len("static "):]] + lines[begin + 1:end] + [""]
                longest = max(longest, end - begin)
        if u and not body:
            continue
        own = body + (lines[tail:] if u == 0 else [])
        head = _without_unused_constants(prelude if u == 0 else other_prelude, "\n".join(own))
        units.append(Unit("\n".join(head + decls + [""] + own), kinds[u], longest))
    return units if len(units) > 1 else None

"""A CasADi-generated C file cut into translation units that compile side by side.

gcc compiles one translation unit on one core, and the generated coupled step is one file
whose time goes into a few long straight-line functions (for one vehicle on a 2-unit
window of 60 modes: ``vehicle_forces`` 10.8 thousand lines, ``vehicle_kinematics`` 6.7
thousand, of 31.6 thousand). :func:`split_source` moves whole functions into further
units so that each core compiles a share; the code of every function is unchanged (its
``static`` dropped so that the units can call each other), so the library computes the
same numbers bit for bit (no ``-ffast-math``: gcc does not reassociate floating point,
and no function of that size was inlined before).

The layout it relies on is CasADi's (3.6 to 3.8): a prelude (macros, helper functions,
sparsity constants), then ``static int casadi_fN(...) {`` definitions each closed by a
``}`` alone on a line, then the exported interface. Anything else - no such functions,
a function that does not close, a helper it does not recognise - gives ``None``, and
the caller compiles the file whole as before.
"""

from __future__ import annotations

import re

__all__ = ["split_source"]

_FUNCTION = re.compile(r"^static int (casadi_f\d+)\((.*)\) \{$")
_HELPER = re.compile(r"^(casadi_real|casadi_int|void|int) (casadi_\w+)\(")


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


def split_source(text: str, parts: int, min_lines: int = 2000) -> list[str] | None:
    """``text`` (one generated C file) as ``parts`` translation units or fewer: the first
    holds the prelude, the small functions and the exported interface; the others the
    longest functions, shared out longest first to the unit with the fewest lines.  Every
    unit declares every generated function.  None when the file is too small to gain
    (its longest function under ``min_lines``) or its layout is not the expected one."""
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
    sizes = sorted(((end - begin, k) for k, (begin, end, _, _) in enumerate(funcs)), reverse=True)
    if sizes[0][0] < min_lines:
        return None
    load = [sum(e - b for b, e, _, _ in funcs)] + [0] * (parts - 1)  # unit 0 starts with everything
    home = [0] * len(funcs)
    for n, k in sizes:
        target = min(range(1, parts), key=lambda u: load[u])
        if load[target] + n > load[0] - n:  # moving it would not shorten the longest unit
            continue
        home[k], load[target], load[0] = target, load[target] + n, load[0] - n
    if not any(home):
        return None
    prelude = lines[:first]
    other_prelude = _private_prelude(prelude)
    if other_prelude is None:
        return None
    decls = [f"int {name}({params});" for _, _, name, params in funcs]
    units = []
    for u in range(max(home) + 1):
        body = []
        for k, (begin, end, name, _) in enumerate(funcs):
            if home[k] == u:
                body += [lines[begin][len("static "):]] + lines[begin + 1:end] + [""]
        head = prelude if u == 0 else other_prelude
        units.append("\n".join(head + decls + [""] + body + (lines[tail:] if u == 0 else [])))
    return units

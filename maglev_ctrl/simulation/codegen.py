"""CasADi functions compiled to C, with a verified on-disk cache.

``compiled(fun, name)`` returns ``fun`` compiled by the system C compiler and loaded with
``casadi.external``; without a compiler, or when compilation fails, it returns ``fun``
itself (CasADi's virtual machine) after one warning.  ``request(fun, name)`` starts the
same in the background and returns a :class:`Build` whose ``result()`` waits for it: the
set-up of a run requests its libraries one after another and their compilers run side by
side (the compiler, hashing and cache writes run in a thread; the CasADi calls, generating
the source and loading the library, stay in the requesting thread).  Within
``with meanwhile(start): ...`` the first wait for a compiler first calls ``start``, which
requests other libraries: the longest compile starts first, the others beside it.

The cache (``cache_dir()``, ``$MAGLEV_CTRL_CACHE`` or ``~/.cache/maglev_ctrl``) holds per
entry ``NAME.so`` and ``NAME.json``; the metadata records the library's size and SHA-256,
the CasADi version, the compiler, the SHA-256 of the generated C source and a build
counter.  The rules that keep a damaged cache from crashing a run:

* a library is loaded only after its size and hash match its metadata (loading a
  truncated shared library maps pages past the end of the file: SIGBUS, no message);
  a library that fails the check, or has no metadata, is rebuilt after one warning;
* entries are written under a temporary name in the cache folder and moved into place
  with ``os.replace`` (library first, metadata last), so a reader sees either the old or
  the new complete file, never a partial one, and a process that has the old library
  mapped keeps its intact copy;
* building takes an exclusive lock on ``NAME.lock`` (``fcntl.flock``): a second process
  that needs the same entry waits, re-checks and loads what the first one built (in one
  process, a second request of an entry being built joins that build);
* the zero array CasADi emits for absent arguments (as long as the longest argument) is
  made a zero-initialised variable, which takes no room in the library.

``name`` must identify the function exactly (the simulation kernel puts a hash of the
function's graph, the CasADi version and the platform in it); the loaded library is also
checked to have the inputs and outputs of ``fun``.

A library requested with ``native=True`` (the coupled kernels) is compiled for this
machine's processor (``-march=native``: its fused multiply-add and vector instructions;
measured on the 2-core development machine, the base case's compiled kernel took 8.6
against 12.4 ms).  Its entry name then ends in a tag of what the compiler makes of
``-march=native`` here (:func:`native_tag`), so a cache shared by machines of other
processors keeps one entry per processor and never loads another's; its results differ
from a portable build's by rounding (the fused operations round once).
A library asked for with ``fused=False`` as well (the irregularity evaluators, whose
values must equal the NumPy evaluator's) gets the processor's vector instructions but no
fused operations (``-ffp-contract=off``): the portable build's numbers bit for bit, under
``<name>_u<tag>``.  ``MAGLEV_CTRL_NATIVE=0``, or a compiler that does not take the
option, builds portable code under the plain name.

Messages go through :mod:`warnings` (fallbacks, rebuilds) and the ``maglev_ctrl.codegen``
logger (what is compiled, how long it took, the compiler's output); the caller decides
what to show.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import shutil
import subprocess
import re
import tempfile
import threading
import time
import warnings
from pathlib import Path

import casadi as ca

from .atomic import atomic_write
from .csplit import split_source

try:  # POSIX; elsewhere builds are not serialised between processes
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

__all__ = ["compiler_available", "cache_dir", "compiled", "request", "Build", "meanwhile", "verify_entry",
           "unit_options", "CompileWarning", "native_tag", "NATIVE_FLAG", "UNFUSED_FLAG"]

log = logging.getLogger("maglev_ctrl.codegen")

OPTIMIZE = "-O2"  # the default optimisation level; request(optimize=...) per library
CFLAGS = ("-shared", "-fPIC")
MAX_UNITS = 4  # a large generated file is compiled as at most this many units side by side (csplit.Unit)
NATIVE_FLAG = "-march=native"  # the option of a request(native=True) library (see the module text)
UNFUSED_FLAG = "-ffp-contract=off"  # with it: no fused multiply-add, the portable build's numbers bit for bit
# the options of the units of loop code (csplit.Unit.loops: the MX glue) of a split file
# built at OPTIMIZE: no inlining of the helper loops (measured: the 16-slot kernel's glue
# 14.7 -> 4.7 s of gcc time, the kernel within 2 %; plain -O1 made it 14 % slower), and
# the loops vectorised where that needs no run-time alias check: the glue's loops run over
# w + constant offsets, which gcc tells apart, but over 146 or 30 entries, which the
# "very-cheap" model left scalar for want of a whole number of vectors (measured with
# "cheap": the base case's kernel 6.3-6.6 against 7.4-8.0 ms, the 10-car train's 78
# against 88-91 ms; first runs with an empty cache within 0.5 s).  -fexpensive-optimizations
# is what lets gcc insert ``vzeroupper`` after the loops' 256-bit vector code: without it a
# vehicle function called next ran every libm call (the nonlinear magnet's fmax, fmin) in
# the slow mixed AVX/SSE state, and the nonlinear kernel took 6x as long; its compile time
# is within the noise (2.1-2.7 against 2.5-3.0 s for the train kernel's loop unit)
LOOP_FLAGS = ("-O1", "-ftree-loop-vectorize", "-fvect-cost-model=cheap", "-fexpensive-optimizations")
# added to a unit of straight-line code (csplit.Unit: CasADi's SX functions) built at
# OPTIMIZE that holds a function of LONG_FUNCTION lines or more: gcc's value numbering walks
# the aliasing stores of a load up to 1000 times by default, and in one basic block of
# thousands of stores through the work pointers that walk grows with the square of its
# length (``-ftime-report``: a fifth of gcc's time, "alias stmt walking"); with 200, the
# critical unit of the mixed layout's simple + FE kernel (the rows of 90 modes, 7.6
# thousand lines) took 2.3-3.1 against 3.3-4.8 s.  The vehicle's rates and forces (2-3
# thousand lines, the hot functions) keep the default: with the limit everywhere the
# Sec. 5.3 train's kernel was 3 % slower
STRAIGHT_FLAGS = ("--param=sccvn-max-alias-queries-per-access=200",)
LONG_FUNCTION = 5000


class CompileWarning(UserWarning):
    """A compiled-code problem the run survives: a rebuilt cache entry or the VM fallback."""


def compiler_available() -> str | None:
    """Path of the C compiler for compiled code (``$CC``, else gcc, cc, clang), or None;
    ``MAGLEV_CTRL_NO_COMPILE`` set to anything non-empty disables compilation."""
    if os.environ.get("MAGLEV_CTRL_NO_COMPILE"):
        return None
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return shutil.which(cc)
    return None


def cache_dir() -> Path:
    """The compiled-code cache folder (created if missing)."""
    d = os.environ.get("MAGLEV_CTRL_CACHE")
    path = Path(d) if d else Path.home() / ".cache" / "maglev_ctrl"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _paths(name: str) -> tuple[Path, Path, Path]:
    d = cache_dir()
    return d / f"{name}.so", d / f"{name}.json", d / f"{name}.lock"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@functools.lru_cache(maxsize=8)
def _compiler_id(cc: str) -> str:
    """``cc`` and the first line of ``cc --version``."""
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    first = out.strip().splitlines()[0] if out.strip() else "unknown version"
    return f"{cc} ({first})"


@functools.lru_cache(maxsize=8)
def _native_tag(cc: str) -> str | None:
    try:
        out = subprocess.run([cc, NATIVE_FLAG, "-###", "-x", "c", "-c", "-o", os.devnull, "-"], input="",
                             capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    # the compiler's own command with the target spelt out: gcc's -march=<cpu> and every
    # -m<isa>, clang's -target-cpu <cpu> and -target-feature <isa> pairs
    words = [w.strip('"\'') for w in out.stderr.split()]
    target = [w for w in words if w.startswith("-m")]
    target += [f"{w} {v}" for w, v in zip(words, words[1:]) if w in ("-target-cpu", "-target-feature")]
    if not any(w.startswith(("-march=", "-target-cpu")) for w in target):
        return None  # the option was not understood as a processor target
    return hashlib.sha256(" ".join(sorted(set(target))).encode()).hexdigest()[:10]


def native_tag(cc: str | None = None) -> str | None:
    """A short hash of the processor target ``-march=native`` means to the compiler ``cc``
    (default :func:`compiler_available`) on this machine, or None when native code is off
    (``MAGLEV_CTRL_NATIVE=0``, no compiler, or a compiler that rejects the option)."""
    cc = cc or compiler_available()
    if cc is None or os.environ.get("MAGLEV_CTRL_NATIVE", "1").strip() == "0":
        return None
    return _native_tag(cc)


@functools.lru_cache(maxsize=8)
def _accepts(cc: str, flags: tuple[str, ...]) -> bool:
    """Whether the compiler ``cc`` compiles a tiny file with ``flags``."""
    try:
        out = subprocess.run([cc, *flags, "-x", "c", "-c", "-o", os.devnull, "-"], input="int maglev_probe;\n",
                             capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0


def unit_flags(cc: str, flags: list[str], loops: bool, longest: int = 0) -> list[str]:
    """The options of one translation unit of a split file built with ``flags`` (the
    optimisation level first): a unit of loop code built at :data:`OPTIMIZE` gets
    :data:`LOOP_FLAGS` in place of it, a unit of straight-line code whose ``longest``
    function has :data:`LONG_FUNCTION` lines or more :data:`STRAIGHT_FLAGS` after it, when
    the compiler takes them."""
    if loops and flags and flags[0] == OPTIMIZE and _accepts(cc, LOOP_FLAGS):
        return [*LOOP_FLAGS, *flags[1:]]
    if not loops and longest >= LONG_FUNCTION and flags and flags[0] == OPTIMIZE and _accepts(cc, STRAIGHT_FLAGS):
        return [*flags, *STRAIGHT_FLAGS]
    return list(flags)


def verify_entry(name: str) -> str | None:
    """Why the cache entry ``name`` cannot be loaded, or None when it can: the library and
    its metadata exist, the size and SHA-256 match, and it was built with this CasADi and,
    when compiled as a split file, with this version's options for its translation units
    (:func:`unit_options`)."""
    so, meta_path, _ = _paths(name)
    if not so.exists():
        return "missing"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        return "no metadata file"
    except (OSError, ValueError) as exc:
        return f"unreadable metadata ({exc.__class__.__name__})"
    size = so.stat().st_size
    if size != meta.get("library_size"):
        return f"library is {size} bytes, its metadata says {meta.get('library_size')}"
    if _sha256(so) != meta.get("library_sha256"):
        return "library SHA-256 differs from its metadata"
    if meta.get("casadi_version") != ca.__version__:
        return f"built with CasADi {meta.get('casadi_version')}, this is {ca.__version__}"
    if meta.get("loop_units_cflags") is not None and meta.get("unit_options") != unit_options():
        return "built with other options for its translation units than this version's"
    return None


def unit_options() -> dict:
    """The options this version gives the translation units of a split file
    (:func:`unit_flags`), as a library's metadata records them: an entry built with
    others is rebuilt (the same graph compiled otherwise may round otherwise: the
    vectorised loop code contracts multiply-adds differently)."""
    return {"loops": list(LOOP_FLAGS), "long_straight": list(STRAIGHT_FLAGS), "long_function": LONG_FUNCTION}


def _write_atomic(path: Path, data_from: Path | None = None, text: str | None = None) -> None:
    """Write ``path`` complete or not at all (:func:`~.atomic.atomic_write`), from a file or a text."""
    with atomic_write(path, "wb") as out:
        if data_from is not None:
            with open(data_from, "rb") as src:
                shutil.copyfileobj(src, out)
        else:
            out.write(text.encode())


# CasADi declares a constant zero array as long as the largest argument for arguments that
# are not given; as a zero-initialised variable it takes no room in the library (the hermite
# evaluators' 5 M-value grid arguments made it 5 MB) and is still never written
_ZEROS = re.compile(r"^static const casadi_real casadi_zeros\[(\d+)\] = *\n *\{0\.\};$", re.M)


def _generate(fun: ca.Function, name: str, folder: str) -> Path:
    """The C source of ``fun`` in ``folder`` (CasADi work: done in the requesting thread)."""
    src = Path(folder) / f"{name}.c"
    cg = ca.CodeGenerator(src.name, {"with_header": False, "mex": False})
    cg.add(fun)
    cg.generate(folder + os.sep)
    text = src.read_text()
    lean = _ZEROS.sub(r"static casadi_real casadi_zeros[\1];", text, count=1)
    if lean != text:
        src.write_text(lean)
    return src


def _compile_split(cc: str, src: Path, lib: Path, flags: list[str]) -> subprocess.CompletedProcess | None:
    """Compile ``src`` into ``lib`` as translation units side by side, one per core
    (:func:`~.csplit.split_source`), then link them; None when the file is not worth
    splitting (or this machine has one core): the caller compiles it whole, as it does
    when this fails."""
    parts = split_source(src.read_text(), MAX_UNITS if (os.cpu_count() or 1) > 1 else 1)
    if parts is None:
        return None
    units = []
    for k, part in enumerate(parts):
        unit = src.with_name(f"{src.stem}_unit{k}.c")
        unit.write_text(part.text)
        units.append(unit)
    procs = [subprocess.Popen([cc, *unit_flags(cc, flags, part.loops, part.longest), "-fPIC", "-c", "-o",
                               str(u.with_suffix(".o")), str(u)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
             for u, part in zip(units, parts)]
    errors = [p.communicate()[1] for p in procs]
    if any(p.returncode for p in procs):
        return subprocess.CompletedProcess(procs[0].args, 1, "", "\n".join(errors))
    return subprocess.run([cc, "-shared", "-o", str(lib), *[str(u.with_suffix(".o")) for u in units], "-lm"],
                          capture_output=True, text=True)


def _build(src: Path, name: str, cc: str, what: str, optimize: str = OPTIMIZE,
           processor_flags: tuple[str, ...] = ()) -> None:
    """Compile the generated ``src`` and store library + metadata in the cache (no CasADi
    call: this runs in a build thread), with the ``processor_flags`` (see :func:`request`).
    Raises ``RuntimeError`` with the compiler's first message line when it fails."""
    flags = [optimize, *processor_flags]
    so, meta_path, _ = _paths(name)
    try:
        builds = int(json.loads(meta_path.read_text()).get("builds", 0))
    except (OSError, ValueError, AttributeError):
        builds = 0
    lib = src.with_suffix(".so")
    log.info("compiling %s with %s ...", what or name, cc)
    t0 = time.perf_counter()
    res = _compile_split(cc, src, lib, flags)
    split = res is not None and res.returncode == 0 and lib.exists()
    if not split:
        if res is not None:
            log.debug("split compile of %s failed, compiling it whole:\n%s", name, res.stderr)
        res = subprocess.run([cc, *flags, *CFLAGS, "-o", str(lib), str(src), "-lm"], capture_output=True,
                             text=True)
    if res.returncode != 0 or not lib.exists():
        log.debug("compiler output for %s:\n%s", name, res.stderr)
        first = next((ln for ln in res.stderr.splitlines() if ln.strip()), f"exit status {res.returncode}")
        raise RuntimeError(first.strip()[:300])
    log.info("compiled %s in %.1f s", name, time.perf_counter() - t0)
    meta = {"name": name, "library_size": lib.stat().st_size, "library_sha256": _sha256(lib),
            "casadi_version": ca.__version__, "compiler": _compiler_id(cc), "cflags": [*flags, *CFLAGS],
            "loop_units_cflags": unit_flags(cc, flags, True) if split else None,
            "long_straight_units_cflags": unit_flags(cc, flags, False, LONG_FUNCTION) if split else None,
            "unit_options": unit_options() if split else None, "source_sha256": _sha256(src), "builds": builds + 1,
            "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    with _WRITE_LOCK:  # atomic_write reads the process umask by setting it: one writer at a time
        _write_atomic(so, data_from=lib)
        _write_atomic(meta_path, text=json.dumps(meta, indent=1) + "\n")


@contextlib.contextmanager
def _locked(lock_path: Path):
    with open(lock_path, "a") as fh:
        if fcntl is not None:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _load(fun: ca.Function, so: Path) -> ca.Function:
    ext = ca.external(fun.name(), str(so))
    same = (ext.n_in() == fun.n_in() and ext.n_out() == fun.n_out()
            and all(ext.sparsity_in(i) == fun.sparsity_in(i) for i in range(fun.n_in()))
            and all(ext.sparsity_out(i) == fun.sparsity_out(i) for i in range(fun.n_out())))
    if not same:
        raise RuntimeError(f"{so.name} does not hold a function with the signature of {fun.name()!r}")
    return ext


_LOCAL = threading.local()  # the calls of the innermost `meanwhile` block of this thread


@contextlib.contextmanager
def meanwhile(*starts, idle=()):
    """Within the block, the first wait for a compiler (:meth:`Build.result` or
    :func:`compiled` of a library being built) first calls ``starts`` (functions that
    request other libraries with :func:`request`), so that their compilers run beside the
    one waited for; the calls not made by the end of the block are made then.  The
    ``idle`` functions (work the caller needs later anyway, e.g. an import) are called
    only in such a wait, after ``starts``: with every library cached nothing waits and
    they are not called.  All run in the waiting thread, in the order given."""
    outer = getattr(_LOCAL, "todo", None)
    _LOCAL.todo = todo = (list(starts), list(idle))
    try:
        yield
        _LOCAL.todo = None
        while todo[0]:
            todo[0].pop(0)()
    finally:
        _LOCAL.todo = outer


def _start_meanwhile() -> None:
    todo, _LOCAL.todo = getattr(_LOCAL, "todo", None), None  # none of them waits for itself
    try:
        for calls in todo or ():
            while calls:
                calls.pop(0)()
    finally:
        _LOCAL.todo = todo


class Build:
    """A library requested with :func:`request`: built (if it must be) in a background
    thread while the caller goes on; :meth:`result` waits for it and gives what
    :func:`compiled` gives.

    Only the compiler, the hashing and the cache writes run in the thread: CasADi calls
    (generating the C source, loading the library) stay in the requesting thread, so
    CasADi is never used from two threads at once.  The warnings of the request are issued
    by :meth:`result`, in the caller's thread."""

    def __init__(self, fun: ca.Function, name: str, what: str = "", optimize: str = OPTIMIZE,
                 processor_flags: tuple[str, ...] = ()):
        self.fun, self.name, self.what, self.optimize = fun, name, what, optimize
        self.processor_flags = processor_flags  # e.g. (NATIVE_FLAG,): see request(native=...)
        self._done: ca.Function | None = None
        self._warnings: list[str] = []
        self._error: Exception | None = None
        self._thread: threading.Thread | None = None
        self._result_lock = threading.Lock()

    def _start(self) -> None:
        """Load a verified entry at once, else generate the source and start its build."""
        fun, name = self.fun, self.name
        if os.environ.get("MAGLEV_CTRL_NO_COMPILE"):
            self._done = fun
            return
        cc = compiler_available()
        if cc is None:
            self._warnings.append("maglev_ctrl: no C compiler found (tried $CC, gcc, cc, clang); using CasADi's "
                                  "virtual machine (slower)")
            self._done = fun
            return
        try:
            so, _, _ = _paths(name)
            problem = verify_entry(name)
            if problem is None:
                try:
                    self._done = _load(fun, so)
                    return
                except RuntimeError as exc:  # verified but not loadable (foreign build): rebuild it
                    problem = f"cannot be loaded: {exc}"
            folder = tempfile.mkdtemp(prefix="maglev_ctrl_cg_")
            try:
                src = _generate(fun, name, folder)
            except BaseException:
                shutil.rmtree(folder, ignore_errors=True)
                raise
        except (RuntimeError, OSError) as exc:
            self._error = exc
            return
        # not a daemon: a program that ends (or is interrupted) meanwhile first lets the
        # compiler finish, so the entry is complete in the cache and the sources are removed
        self._thread = threading.Thread(target=self._build_locked, args=(src, cc, problem), name=f"build {name}")
        self._thread.start()

    def _build_locked(self, src: Path, cc: str, problem: str) -> None:
        """The build thread: under the entry's lock, build unless another process did."""
        name = self.name
        try:
            so, _, lock_path = _paths(name)
            with _locked(lock_path):
                now = verify_entry(name)  # another process may have built it while we waited
                if now is not None or problem.startswith("cannot be loaded"):
                    why = now or problem
                    if why != "missing":
                        state = "is out of date" if why.startswith("built with") else "is damaged"
                        self._warnings.append(f"maglev_ctrl: compiled-code cache entry {so.name} {state} "
                                              f"({why}); rebuilding it")
                    _build(src, name, cc, self.what, self.optimize, self.processor_flags)
        except (RuntimeError, OSError) as exc:
            self._error = exc
        finally:
            shutil.rmtree(src.parent, ignore_errors=True)

    def result(self) -> ca.Function:
        """The compiled function, or ``fun`` itself after a :class:`CompileWarning` (as
        :func:`compiled`); waits for the build."""
        return self._finish(3)

    def _finish(self, stacklevel: int) -> ca.Function:
        with self._result_lock:
            if self._thread is not None:
                _start_meanwhile()
                self._thread.join()
                self._thread = None
                if self._error is None:
                    try:
                        self._done = _load(self.fun, _paths(self.name)[0])
                    except (RuntimeError, OSError) as exc:
                        self._error = exc
            if self._error is not None:
                self._warnings.append(f"maglev_ctrl: could not compile or cache {self.name} ({self._error}); "
                                      f"using CasADi's virtual machine (slower)")
                self._done, self._error = self.fun, None
            for message in self._warnings:
                warnings.warn(message, CompileWarning, stacklevel=stacklevel)
            self._warnings = []
            with _PENDING_LOCK:
                if _PENDING.get(self.name) is self:
                    del _PENDING[self.name]
            return self._done


_PENDING: dict[str, Build] = {}  # requested builds not yet collected, by entry name
_PENDING_LOCK = threading.Lock()
_WRITE_LOCK = threading.Lock()


def request(fun: ca.Function, name: str, what: str = "", optimize: str = OPTIMIZE, native: bool = False,
            fused: bool = True) -> Build:
    """Start obtaining ``fun`` compiled as ``name`` (arguments as for :func:`compiled`) and
    return at once: a verified cache entry is loaded now; otherwise the C source is
    generated now and compiled in a background thread, so that several libraries
    requested one after another compile side by side.  ``.result()`` of the returned
    :class:`Build` waits and gives the function; until then a :func:`compiled` or
    :func:`request` of the same ``name`` in this process joins the same build.
    ``optimize`` is the compiler's optimisation option (``"-O1"`` for a library whose
    compile time matters more than a few per cent of its speed); ``native``: compiled for
    this processor, the entry named ``<name>_n<tag>`` (:func:`native_tag`; see the module
    text), when native code is on; ``fused=False`` then keeps multiplies and adds apart
    (``-ffp-contract=off``: the same numbers as the portable build, bit for bit, named
    ``<name>_u<tag>``)."""
    tag = native_tag() if native else None
    flags: tuple[str, ...] = ()
    if tag is not None:
        name, flags = (f"{name}_n{tag}", (NATIVE_FLAG,)) if fused else (f"{name}_u{tag}", (NATIVE_FLAG, UNFUSED_FLAG))
    with _PENDING_LOCK:
        build = _PENDING.get(name)
        if build is not None:
            return build
        build = _PENDING[name] = Build(fun, name, what, optimize, flags)
    try:
        build._start()
    except BaseException:  # e.g. an interrupt while generating: no half-started entry stays
        with _PENDING_LOCK:
            del _PENDING[name]
        raise
    return build


def compiled(fun: ca.Function, name: str, what: str = "", native: bool = False) -> ca.Function:
    """``fun`` compiled to C (cached as ``name`` in :func:`cache_dir`), or ``fun`` itself
    after one :class:`CompileWarning` when there is no compiler or compilation fails.

    ``name`` identifies the function exactly (put a hash of it in the name); ``what`` is a
    short description for the log ("3d vehicle, 30 girder modes").  With
    ``MAGLEV_CTRL_NO_COMPILE`` set, ``fun`` is returned without a warning (asked for).
    ``native``: for this processor (:func:`request`).  Waits for the build; :func:`request`
    is the same without waiting."""
    return request(fun, name, what, native=native)._finish(3)

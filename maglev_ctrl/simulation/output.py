"""Result folders: checked before the run, written atomically, never a mix of two runs.

* :func:`check_output_dir` runs before any long work: the location must be a folder (or
  creatable), writable, and either empty or a folder this toolbox wrote before.  A folder
  that holds files the toolbox did not write is refused (they might be someone's work);
  a folder with the toolbox's own earlier files is reused and exactly those files are
  removed when the new ones are written.
* :func:`write_result` writes ``result.npz``, ``result.csv`` (optional),
  ``summary.json`` and ``time_histories.png`` (complete runs), each atomically, and last
  the manifest ``maglev_ctrl-manifest.json`` listing what it wrote.
* :func:`summary_document` is the schema of ``summary.json`` (and of ``simulate --json``).
* :class:`StreamFolder` is the history store of a streamed run (``Simulation(...,
  stream_to=folder)``, ``simulate --out DIR --stream``): the histories go to ``.npy`` files
  as the run advances (:mod:`.history_store`) and the folder ends as a complete result
  (index, small archive, ``summary.json``) that :meth:`SimulationResult.open
  <maglev_ctrl.simulation.results.SimulationResult.open>` reads back;
  :func:`write_streamed` adds what the command line writes beside it.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from .. import __version__
from ..config.params import ParameterError
from .atomic import atomic_write
from .channels import SUMMARIES, summary_unit, unavailable_summaries
from .history_store import DiskStore, INDEX, stream_files
from .results import SimulationResult, jsonable

__all__ = ["OutputError", "MANIFEST", "SUMMARY_SCHEMA", "OutputFolder", "check_output_dir", "check_output_file",
           "summary_document", "write_result", "write_figures", "write_json", "read_manifest", "RESULT_FILES",
           "StreamFolder", "write_streamed", "manifest_state"]

MANIFEST = "maglev_ctrl-manifest.json"
SUMMARY_SCHEMA = "maglev_ctrl.summary/1"


class OutputError(ParameterError):
    """An output location that cannot be used (the message names it and why)."""


@dataclass
class OutputFolder:
    """A checked output folder: ``earlier`` are the files an earlier run wrote there."""

    path: Path
    earlier: list[str] = field(default_factory=list)


def _probe_writable(d: Path) -> None:
    try:
        fd, tmp = tempfile.mkstemp(prefix=".maglev_ctrl-probe.", dir=d)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{d}: folder is not writable ({exc.strerror or exc}); expected a folder you can "
                          f"write to") from None


def read_manifest(d: Path) -> list[str] | None:
    """Files listed in the folder's manifest (``None`` without one)."""
    f = d / MANIFEST
    if not f.is_file():
        return None
    try:
        doc = json.loads(f.read_text())
        return [str(x) for x in doc["files"]]
    except (OSError, ValueError, KeyError, TypeError):
        raise OutputError(f"{f}: damaged manifest; expected the JSON file maglev_ctrl writes (delete it, or "
                          f"choose another folder)") from None


def check_output_dir(path: str | Path) -> OutputFolder:
    """Check an output folder before the run (see the module text); create it if missing.
    Raises :class:`OutputError` with one line naming the path and the problem."""
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise OutputError(f"{d}: exists and is not a folder; expected a folder for the result files (or a new "
                          f"name)")
    if not d.exists():
        anc = d.parent
        while not anc.exists():
            anc = anc.parent
        if not anc.is_dir():
            raise OutputError(f"{d}: {anc} is a file, not a folder; expected a path whose parents are folders")
        try:
            d.mkdir(parents=True)
        except OSError as exc:
            raise OutputError(f"{d}: cannot create the folder ({exc.strerror or exc}); expected a writable "
                              f"location") from None
    _probe_writable(d)
    own = read_manifest(d) or []
    for p in d.glob(".*.part"):  # a temporary file of ours left by a killed writer
        if any(p.name.startswith(f".{name}.") for name in own + [MANIFEST]):
            p.unlink(missing_ok=True)
    foreign = sorted(p.name for p in d.iterdir() if p.name != MANIFEST and p.name not in own)
    if foreign:
        raise OutputError(f"{d}: holds files maglev_ctrl did not write (not in its {MANIFEST}: "
                          f"{', '.join(foreign[:3])}{' ...' if len(foreign) > 3 else ''}); expected an empty folder "
                          f"or one an earlier run wrote (choose a new folder so nothing is mixed or lost)")
    return OutputFolder(d, [f for f in own if (d / f).exists()])


def write_json(path: Path, doc: Any) -> Path:
    with atomic_write(path, "w") as fh:
        json.dump(jsonable(doc), fh, indent=1)
    return path


def summary_document(res: SimulationResult, config: Any = None) -> dict[str, Any]:
    """The ``summary.json`` document: summaries (NaN ones moved to ``not_available`` with
    the reason), their units, whether the run finished, messages, the scenario, the
    parameters and (with a :class:`~maglev_ctrl.config.load.Config`) the input files'
    hashes."""
    missing = unavailable_summaries(res.summary, res.scenario.get("vehicle_channels", ()))
    summary = {k: v for k, v in res.summary.items() if k not in missing}
    messages = list(res.messages)
    if not res.complete:  # say how far the run got: the time the files hold
        step = float(res.scenario.get("dt_s", 0.0)) * int(res.scenario.get("record_every", 1))
        held = len(res.time) * step
        if "simulated_time_s" in summary and summary["simulated_time_s"] > held + 0.5 * step:
            messages.append(f"interrupted after {held:.6g} s of the planned {summary['simulated_time_s']:.6g} s; "
                            f"the summaries cover the finished part only")
            summary["simulated_time_s"] = held
    doc = {"schema": SUMMARY_SCHEMA, "version": res.version, "complete": res.complete,
           "interrupted": not res.complete, "summary": summary, "not_available": missing,
           "units": {k: summary_unit(k) for k in summary if k in SUMMARIES},
           "n_samples": int(len(res.time)), "messages": messages, "timing_s": dict(res.timing),
           "scenario": res.scenario, "params": res.params}
    if config is not None:
        doc["inputs"] = config.identity()
    return jsonable(doc)


def _remove_earlier(folder: OutputFolder, keep: set[str]) -> list[str]:
    removed = []
    for name in folder.earlier:
        if name not in keep:
            with contextlib.suppress(FileNotFoundError):
                (folder.path / name).unlink()
            removed.append(name)
    return removed


def write_result(res: SimulationResult, folder: OutputFolder, csv: bool = True, figure: bool = True,
                 config: Any = None, on_progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
    """Write the result files into a checked folder; returns ``{"files": {kind: path},
    "removed": [earlier files not rewritten]}``.  Earlier files of the toolbox are
    replaced or removed first, so the folder never mixes two runs.  ``on_progress(fraction,
    name)`` is called after each file."""
    d = folder.path
    plan = ["result.npz"] + (["result.csv"] if csv else []) + ["summary.json"]
    if figure and res.complete and len(res.time) > 1:
        plan.append("time_histories.png")
    removed = _remove_earlier(folder, set(plan))
    write_json(d / MANIFEST, {"files": plan, "state": "writing", "version": res.version})
    files: dict[str, str] = {}
    for k, name in enumerate(plan):
        target = d / name
        if name == "result.npz":
            res.to_npz(target)
        elif name == "result.csv":
            res.to_csv(target)
        elif name == "summary.json":
            write_json(target, summary_document(res, config))
        else:
            _write_figure(res, target)
        files[RESULT_FILES[name]] = str(target)
        if on_progress:
            on_progress((k + 1) / len(plan), name)
    write_json(d / MANIFEST, {"files": plan, "state": "complete", "version": res.version})
    return {"files": files, "removed": removed}


RESULT_FILES = {"result.npz": "npz", "result.csv": "csv", "summary.json": "summary", "time_histories.png": "figure"}


def write_figures(folder: OutputFolder, figures: Mapping[str, Any]) -> dict[str, Any]:
    """Save matplotlib figures ``{file name: figure}`` (PNG) into a checked folder, each
    atomically, with the manifest; earlier files of the toolbox not rewritten are removed."""
    import matplotlib.pyplot as plt

    plan = list(figures)
    removed = _remove_earlier(folder, set(plan))
    write_json(folder.path / MANIFEST, {"files": plan, "state": "writing"})
    files = {}
    for name, fig in figures.items():
        with atomic_write(folder.path / name, "wb") as fh:
            fig.savefig(fh, dpi=110, format="png")
        plt.close(fig)
        files[name] = str(folder.path / name)
    write_json(folder.path / MANIFEST, {"files": plan, "state": "complete"})
    return {"files": files, "removed": removed}


def check_output_file(path: str | Path) -> Path:
    """Check before the work that ``path`` can be written as a file (not a folder, its
    folder exists and is writable)."""
    f = Path(path)
    if f.is_dir():
        raise OutputError(f"{f}: is a folder; expected a file name to write")
    if not f.parent.is_dir():
        raise OutputError(f"{f}: folder {f.parent} does not exist (or is a file); expected an existing folder")
    _probe_writable(f.parent)
    return f


def _write_figure(res: SimulationResult, target: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = res.plot()
    with atomic_write(target, "wb") as fh:
        fig.savefig(fh, dpi=110, format="png")
    plt.close(fig)


def manifest_state(path: str | Path) -> Mapping[str, Any] | None:
    f = Path(path) / MANIFEST
    return json.loads(f.read_text()) if f.is_file() else None


class StreamFolder(DiskStore):
    """The history store of a streamed run in a checked output folder.

    Made when the run starts: the folder is checked again (:func:`check_output_dir`: empty,
    or holding only this toolbox's earlier files); :meth:`start` removes the earlier run's
    files (a folder never mixes two runs), writes the manifest listing every file the run
    will write with the state ``running`` and creates the block files under temporary
    names.  :meth:`finish` (after the block files were renamed into place) writes the small
    archive and the index, ``summary.json`` and last the manifest with the state
    ``complete`` or ``interrupted``, the samples the files hold and the time they cover."""

    def __init__(self, path: str | Path):
        self._checked = check_output_dir(path)
        super().__init__(self._checked.path)

    def start(self) -> None:
        _remove_earlier(self._checked, set())
        write_json(self.folder / MANIFEST, {"files": stream_files(self.files) + ["summary.json"],
                                            "state": "running", "streamed": True, "version": __version__})
        super().start()

    def finish(self, res: SimulationResult) -> SimulationResult:
        meta = {"version": res.version, "complete": res.complete, "summary": res.summary, "scenario": res.scenario,
                "params": res.params, "messages": res.messages}
        files = self.write_index(res.time, res.channels, meta, res.timing) + ["summary.json"]
        write_json(self.folder / "summary.json", summary_document(res))
        res.source = self.folder
        write_json(self.folder / MANIFEST, _stream_manifest(res, files))
        return res


def _stream_manifest(res: SimulationResult, files: list[str]) -> dict[str, Any]:
    every = int(res.scenario.get("record_every", 1))
    return {"files": files, "state": "complete" if res.complete else "interrupted", "streamed": True,
            "version": res.version, "n_samples": int(len(res.time)),
            "simulated_time_s": len(res.time) * every * float(res.scenario.get("dt_s", 0.0))}


def write_streamed(res: SimulationResult, config: Any = None, figure: bool = True,
                   on_progress: Callable[[float, str], None] | None = None) -> dict[str, Any]:
    """Beside a streamed result's own files (``res.source``): ``summary.json`` again with
    the input files' hashes of ``config``, and ``time_histories.png`` (complete runs; drawn
    from the memory maps), each atomically, then the manifest; the same answer as
    :func:`write_result`.  No ``result.csv`` or ``result.npz``: either would pull every
    history into memory."""
    d = Path(res.source)
    doc = dict(manifest_state(d) or {})
    files = list(doc.get("files", []))
    plan = ["summary.json"] + (["time_histories.png"] if figure and res.complete and len(res.time) > 1 else [])
    doc.update(files=files + [f for f in plan if f not in files])
    write_json(d / MANIFEST, doc)  # first: a file being written is already the folder's own
    out = {"histories": str(d / INDEX)}
    for k, name in enumerate(plan):
        if name == "summary.json":
            write_json(d / name, summary_document(res, config))
        else:
            _write_figure(res, d / name)
        out[RESULT_FILES[name]] = str(d / name)
        if on_progress:
            on_progress((k + 1) / len(plan), name)
    return {"files": out, "removed": []}

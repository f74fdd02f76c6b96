"""Result objects of the time simulation: named channels with units, summaries, plots and
file export that records the scenario, the parameters and the version that made them."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .atomic import atomic_write
from .channels import unit_of
from .history_store import HistoryError, open_histories

__all__ = ["SimulationResult", "unit_of", "jsonable", "HistoryError", "CSV_BLOCK_ROWS"]

CSV_BLOCK_ROWS = 4096  # rows of one block of SimulationResult.to_csv (a few MB of text at most per block)


def jsonable(v: Any) -> Any:
    """``v`` with NumPy scalars/arrays as Python numbers/lists and non-finite floats as ``None``."""
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.ndarray):
        return [jsonable(x) for x in v.tolist()]
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    return v


@dataclass
class SimulationResult:
    """Time histories of named channels (SI units, see :attr:`units`) and summaries.

    ``result["span1.mid.deflection"]`` gives an array over :attr:`time`.  Channel names:
    ``vehicle<i>.<model output>`` (e.g. ``vehicle1.bogie1.sensor1.gap``),
    ``vehicle<i>.position`` (the first sensor of the first bogie, as in the paper's Fig. 11),
    ``span<s>.<point>.<quantity>`` with point ``mid``, ``quarter`` or ``x0.30`` (fraction of
    the span) and quantity ``deflection``, ``acceleration``, ``bending_moment``,
    ``static_deflection``, ``static_bending_moment`` and, in 3D, ``lateral``,
    ``lateral_acceleration``, ``twist``, ``twist_acceleration``.

    A streamed run (``Simulation(..., stream_to=folder)``) returns a result whose stored
    channels are read-only memory maps of the folder's files (:attr:`source`); everything
    else (names, summaries, metadata, plots, export) is the same.  :meth:`open` reads such a
    folder again later.
    """

    time: np.ndarray
    channels: dict[str, np.ndarray]
    summary: dict[str, Any]
    scenario: dict[str, Any]
    params: dict[str, Any]
    version: str
    complete: bool = True
    messages: list[str] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)
    source: Path | None = None  # the folder a streamed result reads its channels from

    @classmethod
    def open(cls, folder: str | Path) -> "SimulationResult":
        """The result in a folder a streamed run wrote (finished or interrupted): every
        stored channel a read-only memory map of its file, checked first against the
        folder's index (a missing, truncated or foreign file raises
        :class:`~.history_store.HistoryError` naming it)."""
        time, channels, meta = open_histories(folder)
        return cls(time, channels, meta["summary"], meta["scenario"], meta["params"], meta["version"],
                   meta["complete"], meta.get("messages", []), meta.get("timing", {}), Path(folder))

    @property
    def units(self) -> dict[str, str]:
        return {k: unit_of(k) for k in self.channels}

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.channels[name]
        except KeyError:
            close = [k for k in self.channels if name.split(".")[-1] in k][:5]
            raise KeyError(f"no channel {name!r}; e.g. {close or list(self.channels)[:5]}") from None

    def names(self, pattern: str = "") -> list[str]:
        return [k for k in self.channels if pattern in k]

    # ------------------------------------------------------------------ export
    def to_pandas(self):
        """A DataFrame indexed by time (s), one column per channel (needs pandas:
        ``pip install "maglev_ctrl[pandas]"``)."""
        try:
            import pandas as pd
        except ModuleNotFoundError:
            raise ModuleNotFoundError('to_pandas() needs pandas, which is an optional dependency: '
                                      'pip install "maglev_ctrl[pandas]"') from None

        df = pd.DataFrame(self.channels, index=pd.Index(self.time, name="time_s"))
        df.attrs.update({"units": self.units, "summary": jsonable(self.summary), "version": self.version})
        return df

    def metadata(self) -> dict[str, Any]:
        return jsonable({"version": self.version, "complete": self.complete, "summary": self.summary,
                          "scenario": self.scenario, "params": self.params, "messages": self.messages,
                          "units": self.units})

    def to_csv(self, path: str | Path) -> Path:
        """Plain CSV (``pandas.read_csv(path)`` reads it as is): a header row
        ``time_s,<channel> [<unit>],...`` and one row per kept time step.  The metadata
        (scenario, parameters, summary, version) is in :meth:`metadata` and in the
        ``summary.json`` the command line writes beside it.  Written atomically, in blocks
        of :data:`CSV_BLOCK_ROWS` rows, so that a streamed result (channels memory-mapped
        from its files) is written without loading its histories into memory."""
        path = Path(path)
        names = list(self.channels)
        with atomic_write(path, "w") as fh:
            fh.write(",".join(["time_s"] + [f"{n} [{unit_of(n)}]" for n in names]) + "\n")
            for a in range(0, len(self.time), CSV_BLOCK_ROWS):
                rows = slice(a, a + CSV_BLOCK_ROWS)
                block = np.column_stack([self.time[rows]] + [self.channels[n][rows] for n in names])
                np.savetxt(fh, block, delimiter=",", fmt="%.9g")
        return path

    def to_npz(self, path: str | Path) -> Path:
        """Compressed NumPy archive of every channel and the metadata (read back with
        :meth:`from_npz`).  Written atomically."""
        path = Path(path)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, time=self.time, metadata=json.dumps(self.metadata()),
                                **{f"ch:{k}": v for k, v in self.channels.items()})
        return path

    @classmethod
    def from_npz(cls, path: str | Path) -> "SimulationResult":
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["metadata"]))
            ch = {k[3:]: z[k] for k in z.files if k.startswith("ch:")}
            return cls(z["time"], ch, meta["summary"], meta["scenario"], meta["params"], meta["version"],
                       meta["complete"], meta.get("messages", []))

    # ------------------------------------------------------------------ plots
    def plot(self, vehicle: int = 1, span: int = 1, against: str = "position"):
        """The paper's Fig. 11 panels: gap and current at the first sensor, cabin vertical
        acceleration, midspan deflection, bending moment (with the static curves) and
        acceleration, against the first sensor's position (or ``against="time"``)."""
        import matplotlib.pyplot as plt

        x = self.channels.get(f"vehicle{vehicle}.position", self.time) if against == "position" else self.time
        xlabel = "vehicle position [m]" if against == "position" else "time [s]"
        v = f"vehicle{vehicle}."
        sp = f"span{span}.mid."
        panels = [
            (f"{v}bogie1.sensor1.gap", 1e3, "gap deviation, sensor 1 [mm]", None),
            (f"{v}cabin.acc_z", 1.0, "cabin vertical acc. [m/s^2]", None),
            (f"{v}bogie1.loop1.current", 1.0, "current deviation, sensor 1 [A]", None),
            (f"{sp}deflection", 1e3, "midspan deflection [mm]", f"{sp}static_deflection"),
            (f"{sp}bending_moment", 1e-6, "midspan moment [MN m]", f"{sp}static_bending_moment"),
            (f"{sp}acceleration", 1.0, "midspan acceleration [m/s^2]", None),
        ]
        fig, axs = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
        for ax, (name, scale, label, static) in zip(axs.T.ravel(), panels):
            if name in self.channels:
                ax.plot(x, scale * self.channels[name], lw=0.8, label="dynamic")
            if static and static in self.channels:
                ax.plot(x, scale * self.channels[static], "k--", lw=0.8, label="static")
                ax.legend(fontsize=7)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
        for ax in axs[-1]:
            ax.set_xlabel(xlabel)
        sc = self.scenario
        fig.suptitle(f"{sc.get('model')} model, {sc.get('speed_kmh')} km/h, {sc.get('n_vehicles')} vehicle(s), "
                     f"irregularity {sc.get('grade')}: impact factors deflection "
                     f"{self.summary.get('impact_factor_deflection', float('nan')):.3f}, moment "
                     f"{self.summary.get('impact_factor_moment', float('nan')):.3f}", fontsize=9)
        fig.tight_layout()
        return fig

    def plot_channels(self, names: Sequence[str], against: str = "time"):
        import matplotlib.pyplot as plt

        x = self.time if against == "time" else self.channels["vehicle1.position"]
        fig, axs = plt.subplots(len(names), 1, sharex=True, figsize=(9, 2.2 * len(names)), squeeze=False)
        for ax, n in zip(axs[:, 0], names):
            ax.plot(x, self[n], lw=0.8)
            ax.set_ylabel(f"{n}\n[{unit_of(n)}]", fontsize=7)
            ax.grid(alpha=0.3)
        axs[-1, 0].set_xlabel("time [s]" if against == "time" else "vehicle position [m]")
        fig.tight_layout()
        return fig

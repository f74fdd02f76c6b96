"""Every notebook under ``notebooks/`` runs from top to bottom without an error.

The notebooks run with their reduced settings (``MAGLEV_NB_FAST=1``), each in its own
temporary working directory. The kernel is this interpreter: a ``python3`` kernel spec that
points at ``sys.executable`` is written to a temporary directory and put first on
``JUPYTER_PATH``. A ``python3`` spec of another Python installed elsewhere cannot be picked up.
Notebooks are stored without outputs; a test checks that too.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import nbformat
import pytest
from ipykernel.kernelspec import write_kernel_spec
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL = "python3"
CELL_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def jupyter_path(tmp_path_factory) -> str:
    """A data directory holding a ``python3`` kernel spec that launches this interpreter."""
    root = tmp_path_factory.mktemp("jupyter")
    write_kernel_spec(root / "kernels" / KERNEL)
    return str(root)


def test_notebooks_exist():
    assert NOTEBOOKS, f"no notebooks found in {NOTEBOOK_DIR.name}/"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    dirty = [i for i, c in enumerate(nb.cells)
             if c.cell_type == "code" and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, (f"{path.name}: code cells {dirty} hold outputs or execution counts; "
                       "clear all outputs before saving")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch, jupyter_path):
    monkeypatch.setenv("MAGLEV_NB_FAST", "1")
    monkeypatch.setenv("JUPYTER_PATH", jupyter_path)
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's own inline backend shows the figures
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name=KERNEL,
                            resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except CellExecutionError as err:
        message = re.sub(r"\x1b\[[0-9;]*m", "", str(err))  # drop the terminal colour codes
        pytest.fail(f"{path.name} failed (kernel {sys.executable}):\n{message}", pytrace=False)

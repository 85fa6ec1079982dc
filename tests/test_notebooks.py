"""The notebooks: stored without outputs, and run top to bottom in a fresh kernel (small size).

Each notebook is executed with nbclient in a new kernel of the interpreter running the tests,
with ``DYNSHAPE_NB_SMALL=1`` (few Monte Carlo trials, short sweeps) and a scratch working
directory, so that a notebook relying on files it did not create, or writing into the
repository, fails here.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
#: Notebook -> figures it must render (cells whose value is a Figure).
EXPECTED_FIGURES = {"01_sensitivity.ipynb": 3, "02_weights.ipynb": 6, "03_compare.ipynb": 9, "04_closed_loop.ipynb": 2,
                   "05_disturbances.ipynb": 1}
CELL_TIMEOUT_S = 300


def _notebooks() -> list[str]:
    return sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def test_the_notebooks_are_there():
    assert set(EXPECTED_FIGURES) <= set(_notebooks())


@pytest.mark.parametrize("name", _notebooks())
def test_stored_without_outputs(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{name}: cell {i} has outputs"


@pytest.fixture
def this_interpreter_kernel(tmp_path, monkeypatch):
    """A ``python3`` kernel spec for ``sys.executable``, ahead of any user-level spec of that name
    (JUPYTER_PATH is searched first), so the notebooks run with the package under test."""
    spec = tmp_path / "jupyter" / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (dynshape tests)",
        "language": "python",
    }))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("DYNSHAPE_NB_SMALL", "1")
    work = tmp_path / "work"
    work.mkdir()
    return work


@pytest.mark.parametrize("name", _notebooks())
def test_runs_in_a_fresh_kernel(name, this_interpreter_kernel):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT_S,
                            resources={"metadata": {"path": str(this_interpreter_kernel)}})
    client.execute()  # raises CellExecutionError, naming the cell, on the first exception
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    stderr = [o.text for o in outputs if o.output_type == "stream" and o.name == "stderr"]
    assert not any("Traceback" in text for text in stderr), stderr
    figures = sum(1 for o in outputs if "image/png" in o.get("data", {}))
    assert figures >= EXPECTED_FIGURES.get(name, 0), f"{name}: {figures} figures rendered"
    assert list(this_interpreter_kernel.iterdir()) == [], "the notebook wrote files into its working directory"

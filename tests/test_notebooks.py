"""The notebooks run top to bottom at small settings (``NBVJAX_SMALL=1``), executed with nbclient in a
python3 kernel of this environment, with the notebooks directory as the working directory. They are
committed without outputs."""

import os
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NAMES = ("01_quick_start.ipynb", "02_viewpoint_sweep.ipynb", "03_regrasp.ipynb")
CELL_TIMEOUT_S = 600  # per cell; a whole notebook takes about a minute on a laptop CPU


def _read(name):
    return nbformat.read(NOTEBOOKS / name, as_version=4)


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_without_outputs(name):
    nb = _read(name)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code, f"{name} has no code cells"
    assert all(not c.outputs and c.execution_count is None for c in code), (
        f"{name}: clear the outputs before committing"
    )


# The quick start runs by default; the other two (1.5 min each here) only with -m slow.
RUNS = [NAMES[0], *(pytest.param(name, marks=pytest.mark.slow) for name in NAMES[1:])]


@pytest.mark.parametrize("name", RUNS)
def test_notebook_runs_at_small_settings(name, monkeypatch):
    monkeypatch.setenv("NBVJAX_SMALL", "1")  # the kernel inherits this process's environment
    monkeypatch.setenv("JAX_PLATFORMS", os.environ.get("JAX_PLATFORMS", "cpu"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = _read(name)
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()  # raises CellExecutionError (with the traceback) on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.get("output_type") == "error"]
    assert not errors

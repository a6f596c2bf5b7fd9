"""Execute the tutorial notebooks (stored without outputs) with a time limit per cell."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NAMES = ("01_reproduce_paper", "02_fit_an_experiment", "03_model_comparison", "04_initial_m_sensitivity",
         "05_hysteretic_benchmark")
#: Seconds per cell; the slowest cell (the three-model comparison on 4000 samples) takes ~30 s alone
#: on 2 cores, so this leaves room for a loaded CI machine.
CELL_TIMEOUT = 240

pytestmark = pytest.mark.notebooks


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_stored_without_outputs(name):
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{name}: a code cell has stored output"


@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes(name, tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    # jupyter_client runs a "python" kernelspec with sys.executable, so the kernel sees this venv;
    # PATH first in this venv covers a spec that names "python3" another way
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")  # figures are built, not rendered
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    client.execute()
    wall = time.perf_counter() - t0
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, f"{name}: {errors[0]['ename']}: {errors[0]['evalue']}"
    print(f"{name}: executed in {wall:.1f} s")

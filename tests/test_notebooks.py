"""Execute every notebook in notebooks/ (nbclient, a timeout per cell); any error fails the test.

The notebooks are stored without outputs; they run small sizes (stated in each notebook).
"""

import shutil
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parent.parent / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT = 240  # [s]


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks found"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs"), f"{path.name}: outputs must be stripped in git"
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    if path.name.startswith("00_") and shutil.which("dot"):  # the Diagram drawn by Graphviz
        kinds = {k for cell in nb.cells for o in cell.get("outputs", []) for k in o.get("data", {})}
        assert "image/svg+xml" in kinds, f"{path.name}: no SVG of the diagram although dot is installed"

"""calibopt/notebooks/tutorial.ipynb runs from top to bottom (so it cannot rot)."""

from pathlib import Path

import nbformat
from nbclient import NotebookClient


def test_tutorial_notebook_executes(repo, tmp_path):
    nb = nbformat.read(repo / "calibopt" / "notebooks" / "tutorial.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2, "the tutorial's plots"
    assert not list(Path(tmp_path).iterdir()) or all(p.name != "reports" for p in Path(tmp_path).iterdir())

"""The tutorial notebook (docs/tutorial.ipynb) runs as written, so it never rots.

Executed with nbclient on the Jupyter kernel of this interpreter (ipykernel), from a
temporary folder; every cell must run without an error, and the outputs the page shows
must be there: the metrics of both backends, the two figures as PNG, the video, the
environment's return and the comparison's table.
"""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "docs" / "tutorial.ipynb"


@pytest.mark.slow
def test_the_tutorial_runs_and_shows_what_it_says(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for cell in nb.cells:  # what is on disk is the source, never stale outputs
        if cell.cell_type == "code":
            assert not cell.get("outputs"), "commit the notebook without outputs"
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "kinematic {'converged': True" in text and "mujoco    {'converged'" in text
    assert "| nf_robust | 2 |" in text and "observation keys:" in text
    kinds = [k for o in outputs if o.output_type in ("display_data", "execute_result")
             for k in o.data]
    assert kinds.count("image/png") == 2 and "<video" in "".join(
        o.data.get("text/html", "") for o in outputs
        if o.output_type in ("display_data", "execute_result"))

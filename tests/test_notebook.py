"""The README's Python examples as a Jupyter notebook, run headless in a kernel: every
plot() call shows exactly one figure (it showed two when the figure was a cell's last
value: the returned Figure and the inline backend's copy)."""

import re
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="the notebook test needs nbformat (pip install '.[test]')")
nbclient = pytest.importorskip("nbclient", reason="the notebook test needs nbclient (pip install '.[test]')")
pytest.importorskip("ipykernel", reason="the notebook test needs ipykernel (pip install '.[test]')")

ROOT = Path(__file__).resolve().parents[1]


def readme_cells():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_one_figure_per_plot_call(tmp_path, monkeypatch):
    cells = readme_cells()
    plots = [len(re.findall(r"\.plot\(", c)) for c in cells]
    assert sum(plots) >= 2, "the README's examples should plot (assigned and as a cell's last value)"
    assert any(re.search(r"^\S*\.plot\(.*\)\s*(#.*)?$", c.strip().splitlines()[-1]) for c in cells), \
        "one example should end with a plot() call, the case that showed twice"
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(c) for c in cells]
    # Jupyter's default: the inline backend (a CI environment may set Agg for the tests).
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    # The kernel imports ilc as this interpreter does (the installed wheel in CI): a
    # PYTHONPATH to the source tree would import it without its compiled core.
    monkeypatch.delenv("PYTHONPATH", raising=False)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    try:
        client.execute()
    except (RuntimeError, OSError) as exc:  # no kernel could start (nbclient raises RuntimeError for a dead kernel)
        if "Kernel died" in str(exc) or "kernel" in str(exc).lower() and "start" in str(exc).lower():
            pytest.skip(f"no Jupyter kernel could start for {sys.executable}: {exc}")
        raise
    for cell, expected in zip(nb.cells, plots):
        images = [o for o in cell.outputs if "image/png" in o.get("data", {})]
        errors = [o for o in cell.outputs if o.output_type == "error"]
        assert not errors, errors
        assert len(images) == expected, (cell.source, [o.get("output_type") for o in cell.outputs])

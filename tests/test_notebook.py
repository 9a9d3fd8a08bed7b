"""Execute notebooks/analysis.ipynb on a tiny synthetic sweep with nbclient.

The kernel is launched from an explicit kernel spec whose argv is this interpreter
(``sys.executable -m ipykernel_launcher``), so the notebook runs in the project's venv
even when a ``python3`` kernel spec elsewhere on the machine points to another Python.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
from jupyter_client.kernelspec import KernelSpecManager  # noqa: E402
from jupyter_client.manager import KernelManager  # noqa: E402

try:
    from _synthetic import make_sweep
except ImportError:  # pragma: no cover - tests/ imported as a package
    from tests._synthetic import make_sweep

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "analysis.ipynb"
KERNEL = "introspective-dqn-test"


def _kernel_manager(tmp_path: Path) -> KernelManager:
    spec_dir = tmp_path / "kernels" / KERNEL
    spec_dir.mkdir(parents=True)
    (spec_dir / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "introspective-dqn test kernel",
        "language": "python",
    }))
    ksm = KernelSpecManager(kernel_dirs=[str(tmp_path / "kernels")])
    return KernelManager(kernel_name=KERNEL, kernel_spec_manager=ksm)


def _text(nb) -> str:
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                parts.append(out["text"])
            elif "data" in out:
                parts.append(str(out["data"].get("text/markdown", "")))
                parts.append(str(out["data"].get("text/plain", "")))
    return "\n".join(parts)


def test_notebook_runs_on_synthetic_sweep(tmp_path, monkeypatch):
    sweep = make_sweep(tmp_path / "multirun", {"shaping=none": 0.0, "shaping=introspective": 40.0},
                       job_seeds=(0,), population=4, n_episodes=120)
    monkeypatch.setenv("SWEEP_DIR", str(sweep))
    monkeypatch.setenv("N_BOOT", "100")
    monkeypatch.setenv("BLOCK", "40")
    monkeypatch.setenv("SMOOTH", "10")
    repo = str(NOTEBOOK.parents[1])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (repo, os.environ.get("PYTHONPATH")) if p))

    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, km=_kernel_manager(tmp_path), timeout=120,
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    client.execute()  # raises CellExecutionError on any failing cell

    text = _text(nb)
    assert f"python: {sys.executable}" in text  # the kernel is this venv's interpreter
    assert "`shaping=introspective`" in text  # the summary markdown was rendered
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) == 3  # curves over episodes, over env steps, block p-values
    assert not list(sweep.rglob("analysis"))  # the notebook writes nothing into the sweep

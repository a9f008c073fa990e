"""Every notebook runs under papermill at profile=smoke, into a scratch folder."""

from __future__ import annotations

import json

import mlflow
import pytest

from robustvla.notebooks import list_notebooks, run_notebook
from robustvla.track.rerun_rec import verify_rrd

pytestmark = pytest.mark.slow
NOTEBOOKS = list_notebooks()


def test_notebooks_exist_with_parameters_cell():
    assert NOTEBOOKS, "no notebooks found"
    for nb in NOTEBOOKS:
        cells = json.loads(nb.read_text())["cells"]
        tagged = [c for c in cells if "parameters" in c.get("metadata", {}).get("tags", [])]
        assert len(tagged) == 1 and "profile" in "".join(tagged[0]["source"]), nb.name
        assert json.loads(nb.read_text())["metadata"]["kernelspec"]["name"] == "python3"


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_at_smoke(notebook, test_out, mlflow_store):
    reports = test_out / "reports"
    executed = run_notebook(notebook, "smoke", reports_dir=reports, out_dir=test_out / "executed")
    assert executed.exists()
    if notebook.stem == "00_quickstart":
        rrds = list((reports / "smoke").glob("quickstart_*.rrd"))
        assert rrds
        verify_rrd(rrds[0])
        assert (reports / "smoke" / "quickstart_frames.png").stat().st_size > 1000
        runs = mlflow.search_runs(experiment_names=["robustvla/smoke/quickstart"], output_format="list")
        assert runs and runs[0].info.status == "FINISHED"
        assert runs[0].data.params["profile"] == "smoke" and "length" in runs[0].data.metrics
        arts = [a.path for a in mlflow.MlflowClient().list_artifacts(runs[0].info.run_id, "rerun")]
        assert arts and arts[0].endswith(".rrd")


def test_failed_notebook_keeps_the_previous_good_copy(tmp_path):
    import nbformat

    nb = nbformat.v4.new_notebook()
    p = nbformat.v4.new_code_cell("profile = 'cpu'\nfail = False")
    p.metadata["tags"] = ["parameters"]
    nb.cells = [p, nbformat.v4.new_code_cell("assert not fail, 'asked to fail'")]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    src = tmp_path / "01_demo.ipynb"
    nbformat.write(nb, src)
    out = tmp_path / "out"
    good = run_notebook(src, "smoke", out_dir=out)
    before = good.read_text()
    with pytest.raises(Exception, match="asked to fail"):
        run_notebook(src, "smoke", out_dir=out, parameters={"fail": True})
    assert good.read_text() == before
    assert (out / "01_demo.failed.ipynb").exists()

"""The run report of the md and dpd workflows (docs/design.md §7.4): written by ``mzdpd run``,
written again by ``mzdpd report RUN``, every quantity with its error against its target, no raw
dict or list in the page, and a deviation that is computed, not copied."""

from __future__ import annotations

import json
import re

import pytest

from mzdpd.cli import main
from mzdpd.validation.figures import TimeSeries, thermo_figure
from mzdpd.validation.report import ReportFigure, RunQuantity, write_run_report

pytestmark = pytest.mark.usefixtures("one_numba_thread")

MD_SCENE = """
[scene]
name = "tiny_melt"
workflow = "md"
seed = 5
[md]
system = "star_melt"
dt = 0.005
equilibration_steps = 100
production_steps = 400
cg_interval = 10
atom_interval = 200
thermo_interval = 20
checkpoint_interval = 200
threads = 1
[md.star_melt]
n_stars = 4
arms = 3
beads_per_arm = 3
[mapping]
scheme = "molecule"
cg_cutoff = 1.7
"""

DPD_SCENE = """
[scene]
name = "tiny_fluid"
workflow = "dpd"
seed = 3
[system]
kT = 1.0
box = [4.0, 4.0, 4.0]
[system.beads.A]
mass = 1.0
density = 3.0
[model]
cutoff = 1.0
[model.pairs."A-A"]
conservative = "groot_warren"
a = 25.0
friction = "groot_warren"
friction_parallel = 4.5
friction_perpendicular = 0.0
[dpd]
integrator = "shardlow"
dt = 0.02
equilibration_steps = 200
steps = 1000
threads = 1
thermo_interval = 10
trajectory_interval = 0
[dpd.observables]
rdf = true
rdf_bins = 40
rdf_r_max = 1.9
rdf_interval = 10
msd = true
vacf = true
correlation_interval = 2
correlation_lags = 50
"""

_RAW = re.compile(r"[{}\[\]]")


def _quantities(run):
    record = json.loads((run / "report" / "metrics.json").read_text())
    assert record["kind"] == "run"
    return record, {q["name"]: q for q in record["quantities"]}


def _text_of(html: str) -> str:
    """The page's text outside tags, style and embedded images."""
    html = re.sub(r"<style>.*?</style>", "", html, flags=re.S)
    html = re.sub(r'src="data:[^"]*"', "", html)
    return re.sub(r"<[^>]+>", " ", html)


def test_md_workflow_writes_a_run_report_and_report_writes_it_again(tmp_path, capsys):
    scene = tmp_path / "md.toml"
    scene.write_text(MD_SCENE)
    run = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(run), "--quiet"]) == 0
    record, q = _quantities(run)
    summary = json.loads((run / "md" / "md_summary.json").read_text())
    # the report shows the MD's own numbers, with their errors, against the thermostat's T
    assert q["temperature"]["value"] == summary["temperature"]["mean"]
    assert q["temperature"]["error"] == summary["temperature"]["error"] > 0
    assert q["temperature"]["reference"] == pytest.approx(
        summary["kT_target"] / 0.00831446261815324
    )
    assert q["pressure"]["error"] > 0 and q["beads (mapped on the fly)"]["value"] == 4
    assert q["production"]["value"] == pytest.approx(400 * 0.005)
    assert set(record["figures"]) == {"thermo", "rdf"}
    html = (run / "report" / "report.html").read_text()
    assert not _RAW.search(_text_of(html)), "a raw dict or list in the page"
    before = html
    (run / "report" / "report.html").unlink()
    assert main(["report", str(run)]) == 0
    assert "report written" in capsys.readouterr().out
    assert (run / "report" / "report.html").read_text() == before


def test_dpd_workflow_writes_a_run_report(tmp_path):
    scene = tmp_path / "dpd.toml"
    scene.write_text(DPD_SCENE)
    run = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(run), "--quiet"]) == 0
    record, q = _quantities(run)
    summary = json.loads((run / "dpd" / "summary.json").read_text())
    kT = q["k_BT kinetic"]
    assert kT["value"] == summary["kT_kinetic"]["mean"] and kT["reference"] == 1.0
    # Shardlow at Δt = 0.02 holds k_BT: the report's own number is within a few % of target
    assert abs(kT["value"] - 1.0) < 0.05
    assert q["largest |total momentum|"]["value"] < 1e-10
    assert {"thermo", "rdf", "dynamics"} <= set(record["figures"])
    html = (run / "report" / "report.html").read_text()
    assert not _RAW.search(_text_of(html)), "a raw dict or list in the page"


def test_the_deviation_from_the_reference_is_computed_in_percent_and_sigma(tmp_path):
    png = thermo_figure([TimeSeries("T", "K", [0.0, 1.0, 2.0], [1.0, 1.2, 1.1], 1.1, 0.01, 1.0)])
    files = write_run_report(
        tmp_path,
        "t",
        "a test",
        [RunQuantity("k_BT", 1.1, "kJ/mol", 0.01, 1.0), RunQuantity("zero ref", 0.5, "", 0.1, 0.0)],
        [ReportFigure("thermo", png)],
    )
    html = files.html.read_text()
    assert "1.1 ± 0.01" in html or "1.100 ± 0.010" in html
    assert "+10.00% (10.0 σ)" in html
    record = json.loads(files.metrics.read_text())
    assert record["quantities"][1]["reference"] == 0.0
    with pytest.raises(ValueError, match="reserved"):
        write_run_report(tmp_path / "bad", "t", "s", [], [ReportFigure("report", png)])
    assert not (tmp_path / "bad").exists()

"""The workflow runner: cache keys, manifests, reruns, interrupted stages (docs/design.md §8)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mzdpd.config import parse_scene
from mzdpd.config.errors import ConfigError
from mzdpd.pipeline.graph import Stage, Workflow, load_workflow
from mzdpd.pipeline.runner import MANIFEST, Pipeline

ROOT = Path(__file__).resolve().parents[1]

SCENE = {
    "scene": {"name": "keys", "workflow": "mzdpd", "seed": 1},
    "md": {
        "system": "star_melt",
        "dt": 0.005,
        "equilibration_steps": 10,
        "production_steps": 100,
        "star_melt": {"n_stars": 4, "arms": 3, "beads_per_arm": 2},
    },
    "mapping": {"cg_cutoff": 2.0},
    "estimate": {"potential": "bi", "compare": ["fm"]},
    "dpd": {"integrator": "shardlow", "dt": 0.02, "steps": 100},
}


def scene_with(**changes):
    data = copy.deepcopy(SCENE)
    for path, value in changes.items():
        *tables, key = path.split("__")
        target = data
        for t in tables:
            target = target.setdefault(t, {})
        target[key] = value
    return parse_scene(data)


def changed_keys(tmp_path, **changes) -> set[str]:
    before = Pipeline(scene_with(), tmp_path).keys
    after = Pipeline(scene_with(**changes), tmp_path).keys
    assert set(before) == set(after)
    return {name for name in before if before[name] != after[name]}


def test_every_workflow_loads_and_orders_its_stages():
    for name in ("mzdpd", "static", "from_trajectory", "md", "dpd"):
        workflow = load_workflow(name)
        assert workflow.name == name and workflow.default_outputs
    stages = [s.name for s in Pipeline(scene_with(), Path("unused")).stages]
    assert stages == ["md", "rdf", "bi", "fm", "friction", "model", "dpd", "validate", "report"]


def test_cache_keys_change_exactly_when_they_must(tmp_path):
    assert changed_keys(tmp_path) == set()
    assert changed_keys(tmp_path, dpd__dt=0.01) == {"dpd", "validate", "report"}
    assert changed_keys(tmp_path, estimate__fm={"knots": 12}) == {"fm", "validate", "report"}
    assert changed_keys(tmp_path, md__production_steps=200) == {
        "md",
        "rdf",
        "bi",
        "fm",
        "friction",
        "model",
        "dpd",
        "validate",
        "report",
    }
    assert changed_keys(tmp_path, estimate__rdf={"bins": 50}) == {
        "rdf",
        "bi",
        "model",
        "dpd",
        "validate",
        "report",
    }


def test_stages_a_scene_does_not_need_do_not_run():
    given = scene_with(estimate__friction={"method": "given", "friction_parallel": 5.0})
    names = [s.name for s in Pipeline(given, Path("unused")).stages]
    assert "friction" not in names and "ibi" not in names
    assert [s.name for s in Pipeline(given, Path("unused"), until="model").stages] == [
        "md",
        "rdf",
        "bi",
        "model",
    ]
    with pytest.raises(ConfigError, match=r"scene\.outputs: 'bogus' is not a stage"):
        Pipeline(scene_with(scene__outputs=["bogus"]), Path("unused"))


# ---- the runner on a workflow of cheap stages -----------------------------------------------

CALLS: list[str] = []


def _write(context, text: str) -> dict:
    CALLS.append(context.stage.name)
    if context.stage.name == "b" and context.scene.dpd.steps == 13:
        (context.folder / "half.txt").write_text("half")
        raise KeyboardInterrupt
    for name, folder in context.inputs.items():
        assert (folder / MANIFEST).is_file(), f"{name} read without a manifest"
    (context.folder / "out.txt").write_text(text)
    return {"text": text}


def stage_a(context):
    return _write(context, f"a{context.scene.md.dt}")


def stage_b(context):
    return _write(
        context, (context.input("a") / "out.txt").read_text() + f"b{context.scene.dpd.dt}"
    )


def stage_c(context):
    return _write(context, (context.input("b") / "out.txt").read_text() + "c")


CHEAP = Workflow(
    name="cheap",
    description="three stages in a row",
    stages=(
        Stage("a", f"{__name__}:stage_a", config=("md.dt",)),
        Stage("b", f"{__name__}:stage_b", ("a",), ("dpd",)),
        Stage("c", f"{__name__}:stage_c", ("b",)),
    ),
    default_outputs=("c",),
)


def run_cheap(tmp_path, **changes):
    CALLS.clear()
    pipeline = Pipeline(scene_with(**changes), tmp_path / "run", workflow=CHEAP)
    rows = pipeline.run(echo=lambda *_: None)
    return pipeline, [r["stage"] for r in rows if r["action"] == "ran"]


def test_rerun_does_nothing_and_a_change_reruns_only_what_depends_on_it(tmp_path):
    _, ran = run_cheap(tmp_path)
    assert ran == ["a", "b", "c"]
    assert (tmp_path / "run" / "c" / "out.txt").read_text() == "a0.005b0.02c"
    _, ran = run_cheap(tmp_path)
    assert ran == [] and CALLS == []
    pipeline = Pipeline(scene_with(dpd__dt=0.04), tmp_path / "run", workflow=CHEAP)
    status = {s.name: s for s in pipeline.status()}
    assert status["a"].state == "done"
    assert status["b"].state == "stale" and "dpd.dt: 0.02 -> 0.04" in status["b"].reason
    assert status["c"].state == "stale" and "input b changed" in status["c"].reason
    _, ran = run_cheap(tmp_path, dpd__dt=0.04)
    assert ran == ["b", "c"]
    assert (tmp_path / "run" / "c" / "out.txt").read_text() == "a0.005b0.04c"
    manifest = json.loads((tmp_path / "run" / "b" / MANIFEST).read_text())
    assert manifest["files"]["out.txt"]["size"] == len("a0.005b0.04")


def test_interrupted_stage_leaves_nothing_trusted_and_is_redone(tmp_path):
    run_cheap(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        run_cheap(tmp_path, dpd__steps=13)
    b = tmp_path / "run" / "b"
    assert not (b / MANIFEST).exists() and (b / "half.txt").exists()
    pipeline = Pipeline(scene_with(), tmp_path / "run", workflow=CHEAP)
    # c's manifest still holds the key of the b it was made from: b is redone, c kept
    assert [s.state for s in pipeline.status()] == ["done", "incomplete", "done"]
    _, ran = run_cheap(tmp_path)
    assert ran == ["b"] and not (b / "half.txt").exists()
    assert (b / "out.txt").read_text() == "a0.005b0.02"


def test_a_second_run_in_the_same_folder_is_refused_while_the_first_works(tmp_path):
    """The run folder is locked (flock on .mzdpd.lock) while a run works in it; the lock goes
    with its holder, so a later run proceeds."""
    import fcntl

    from mzdpd.io.errors import OutputError

    run_cheap(tmp_path)
    lock = tmp_path / "run" / ".mzdpd.lock"
    assert lock.is_file()
    with open(lock, "a+") as holder:  # stands for another mzdpd process in the folder
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
        holder.truncate(0)  # as a run does when it takes the lock
        holder.write("pid 4242\n")
        holder.flush()
        CALLS.clear()
        with pytest.raises(OutputError, match=r"another mzdpd run \(pid 4242\)"):
            run_cheap(tmp_path, dpd__dt=0.04)
        assert CALLS == []  # nothing ran
    _, ran = run_cheap(tmp_path, dpd__dt=0.04)
    assert ran == ["b", "c"]


def test_force_reruns_a_stage_and_its_dependents(tmp_path):
    run_cheap(tmp_path)
    CALLS.clear()
    Pipeline(scene_with(), tmp_path / "run", workflow=CHEAP).run(force=("b",), echo=lambda *_: None)
    assert CALLS == ["b", "c"]


def test_a_deleted_output_makes_the_stage_stale(tmp_path):
    run_cheap(tmp_path)
    (tmp_path / "run" / "a" / "out.txt").unlink()
    pipeline = Pipeline(scene_with(), tmp_path / "run", workflow=CHEAP)
    first = pipeline.status()[0]
    assert first.state == "stale" and "out.txt is missing" in first.reason


def test_status_from_the_command_line(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text((ROOT / "configs" / "dpd_fluid.toml").read_text())
    done = subprocess.run(
        [sys.executable, "-m", "mzdpd.cli", "status", str(scene), "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "dpd" in done.stdout and "missing" in done.stdout


# ---- the real mzdpd workflow, end to end, on a tiny melt -------------------------------------

TINY = """
[scene]
name = "tiny_pipeline"
workflow = "mzdpd"
seed = 5

[md]
system = "star_melt"
dt = 0.005
equilibration_steps = 500
production_steps = 3000
cg_interval = 10
atom_interval = 10
thermo_interval = 100
checkpoint_interval = 1500
threads = 1

[md.star_melt]
n_stars = 12
arms = 3
beads_per_arm = 3

[mapping]
cg_cutoff = 2.4

[estimate]
potential = "bi"
compare = ["ibi"]
[estimate.rdf]
bins = 40
[estimate.ibi]
max_iterations = 2
steps = 1000
equilibration_steps = 100
[estimate.friction]
bins = 6
max_lag_ps = 0.5

[dpd]
integrator = "shardlow"
dt = 0.02
steps = 1000
equilibration_steps = 100
thermo_interval = 10
trajectory_interval = 0

[validate]
friction_variants = ["radial+transverse", "radial", "rescaled"]
sweep_dt = [0.02, 0.04]
sweep_ps = 10.0
md_fractions = [0.5, 1.0]
"""


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from mzdpd.cli import main

    folder = tmp_path_factory.mktemp("tiny")
    scene = folder / "tiny.toml"
    scene.write_text(TINY)
    assert main(["run", str(scene), "--out", str(folder / "run"), "--quiet"]) == 0
    return scene, folder / "run"


@pytest.mark.filterwarnings("ignore")
def test_mzdpd_workflow_writes_a_report_with_finite_metrics(tiny_run):
    import math

    _, run = tiny_run
    report = run / "report"
    html = (report / "report.html").read_text()
    assert "data:image/png;base64," in html and "http://" not in html and "https://" not in html
    assert (report / "report.md").is_file()
    metrics = json.loads((report / "metrics.json").read_text())["metrics"]
    for key in (
        "rdf_error",
        "pressure_md",
        "pressure_cg",
        "diffusion_md",
        "diffusion_cg",
        "diffusion_rel_error",
        "vacf_error",
        "speedup",
        "timescale_separation",
    ):
        assert math.isfinite(metrics[key]), key
    # the honest speed-up: plain MD stepping against the engine's stepping, both per ps
    parts = metrics["speedup_parts"]
    assert metrics["speedup"] == pytest.approx(
        parts["md_cpu_seconds_per_ps"] / parts["cg_cpu_seconds_per_ps"], rel=1e-9
    )
    assert parts["definition"] and parts["units"]["cg_cpu_seconds_per_bead_ps"]
    assert parts["n_atoms"] == 120 and parts["n_beads"] == 12
    assert parts["md_timing"]["steps"] > 0 and parts["cg_timing"]["steps"] == 1000
    assert parts["cg_startup"]["numba_cache"] in ("cold", "warm", "in process")
    assert parts["cg_plain_timing"]["steps"] >= 200 and math.isfinite(parts["plain_speedup"])
    # three CG timings, their scatter the error; the headline names the parts in one line
    assert parts["cg_plain_timing"]["repeats"] == 3
    assert len(parts["cg_plain_timing"]["cpu_seconds_per_ps_repeats"]) == 3
    assert math.isfinite(parts["plain_speedup_cg_timing_error"])
    headline = parts["headline"]
    assert f"speed-up {metrics['speedup']:.0f}×" in headline and "Δt = 0.02 ps" in headline
    assert "without observables" in headline and "start-up" in headline
    assert parts["projection"]["molecules"] == 1e5 and parts["projection"]["beads"] == 1e5
    # the whole-stage ratio counts mapping, writing, compilation and observables: lower
    assert math.isfinite(metrics["stage_cpu_ratio"])
    assert metrics["stage_cpu_ratio"] < metrics["speedup"]
    assert metrics["dt_cg"] == 0.02 and metrics["dt_md"] == 0.005
    recommended = metrics["recommended_dt"]
    assert recommended["dt"] in (0.02, 0.04, None) and recommended["rule"]
    rows = metrics["error_vs_runtime"]
    assert len(rows["engine"]) == 4 and len(rows["estimators"]) == 2
    assert all(math.isfinite(r["wall_s"]) for r in rows["engine"])
    assert {v["potential"] for v in metrics["variants"]} == {"bi", "ibi"}
    ibi = json.loads((run / "ibi" / MANIFEST).read_text())["summary"]
    assert 1 <= ibi["iterations"] <= 2 and math.isfinite(ibi["rdf_error"])


def test_rescaled_variant_and_the_full_md_fraction_reuse_what_was_estimated(tiny_run):
    # "rescaled" starts from the radial+transverse run (not run twice): its one rescaling step
    # is D of that run over D_MD; fraction 1 of the estimator rows is the stages' own estimate
    import math

    _, run = tiny_run
    metrics = json.loads((run / "validate" / "validation.json").read_text())["metrics"]
    d_md = metrics["diffusion_md"]["value"]
    rows = {(v["potential"], v["friction"]): v for v in metrics["variants"]}
    for route in ("bi", "ibi"):
        full = rows[(route, "radial+transverse")]
        rescaled = rows[(route, "rescaled")]
        assert rescaled["friction_scale"] == pytest.approx(full["diffusion"] / d_md, rel=1e-12)
        assert rescaled["friction_scale"] != 1.0
    (whole,) = [r for r in metrics["error_vs_runtime"]["estimators"] if r["md_fraction"] == 1.0]
    assert whole["rdf_error"] == 0.0 and whole["diffusion_rel_error"] == 0.0
    assert whole["friction_parallel_rel_error"] == 0.0
    assert whole["diffusion_md"] == d_md
    for key in ("rdf_s", "diffusion_s", "friction_s"):
        assert math.isfinite(whole[key]) and whole[key] > 0.0, key
    (half,) = [r for r in metrics["error_vs_runtime"]["estimators"] if r["md_fraction"] == 0.5]
    assert half["rdf_error"] > 0.0 and half["diffusion_rel_error"] > 0.0


@pytest.mark.filterwarnings("ignore")
def test_the_report_of_the_tiny_run_opens_with_its_verdict_and_draws_the_dynamics(tiny_run):
    import h5py

    _, run = tiny_run
    summary = json.loads((run / "report" / "metrics.json").read_text())
    verdict = {row["key"]: row for row in summary["verdict"]}
    assert set(verdict) == {"rdf", "diffusion", "vacf", "pressure", "compressibility", "speedup"}
    # κ_T needs the dpd stage's trajectory, which the tiny scene does not store
    kappa = verdict.pop("compressibility")
    assert kappa["status"] == "n/a"
    assert any("compressibility: not measured" in n and "trajectory" in n for n in summary["notes"])
    assert all(row["status"] in ("pass", "warn", "fail") for row in verdict.values())
    assert summary["tolerances"]["rdf_error"] == 0.05  # the [validate.tolerances] default
    metrics = summary["metrics"]
    # the MSD fit windows are checked, and the check is in the metrics and the notes
    windows = metrics["diffusive_window"]
    for side in ("md", "cg"):
        assert windows[side]["diffusive"] == (
            abs(windows[side]["local_min"] - 1) <= 0.1
            and abs(windows[side]["local_max"] - 1) <= 0.1
            and abs(windows[side]["exponent"] - 1) <= 0.1
        )
    assert any("Yeh–Hummer" in n for n in summary["notes"])
    assert metrics["coarse_graining"]["n_atoms"] > metrics["coarse_graining"]["n_beads"] > 0
    # the figures' data: MD error bands, the running Green–Kubo integrals per bin
    with h5py.File(run / "validate" / "curves.h5", "r") as f:
        assert f["md/vacf_error"].shape == f["md/vacf"].shape
        assert np.all(f["md/vacf_error"][1:] > 0)
        fr = f["friction"]
        assert fr["running_parallel"].shape == (fr["lag_time"].size, fr["r"].size)
    for name in ("rdf", "msd", "vacf", "green_kubo", "engine_sweep"):
        assert (run / "report" / f"{name}.png").is_file(), name
    html = (run / "report" / "report.html").read_text()
    assert html.index("Verdict") < html.index("Figures")


@pytest.mark.filterwarnings("ignore")
def test_second_run_does_no_work_and_a_new_dpd_dt_reruns_only_dynamics(tiny_run, capsys):
    from mzdpd.cli import main

    scene, run = tiny_run
    capsys.readouterr()
    assert main(["run", str(scene), "--out", str(run)]) == 0
    assert "nothing to do, every stage is done" in capsys.readouterr().out
    changed = scene.parent / "changed.toml"
    changed.write_text(TINY.replace("dt = 0.02\nsteps", "dt = 0.01\nsteps"))
    pipeline = Pipeline(parse_scene_file(changed), run)
    stale = [s.name for s in pipeline.status() if s.state != "done"]
    assert stale == ["dpd", "validate", "report"]


@pytest.mark.filterwarnings("ignore")
def test_dpd_dt_auto_runs_the_dpd_stage_at_a_swept_dt_it_records(tiny_run):
    """dt = "auto": the timestep stage sweeps validate.sweep_dt, writes its choice, and the dpd
    stage runs at it; the other stages are reused."""
    from mzdpd.pipeline.stages.timestep import TIMESTEP_FILE

    scene, run = tiny_run
    auto = scene.parent / "auto.toml"
    # 100 ps per swept dt: the kT check (1 % + 2 sigma) needs it with 12 beads, whose kinetic
    # temperature over 10 ps scattered by 15 % between two noise seeds from the same start
    text = TINY.replace("dt = 0.02\nsteps", 'dt = "auto"\nsteps')
    auto.write_text(text.replace("sweep_ps = 10.0", "sweep_ps = 100.0"))
    pipeline = Pipeline(parse_scene_file(auto), run, until="dpd")
    assert [s.name for s in pipeline.status() if s.state != "done"] == ["timestep", "dpd"]
    pipeline.run(echo=lambda message: None)
    record = json.loads((run / "timestep" / TIMESTEP_FILE).read_text())
    choice = record["choice"]
    assert choice["dt"] in (0.02, 0.04) and record["candidates"] == [0.02, 0.04]
    assert choice["integrator"] == "shardlow" and choice["rule"]
    assert [c["dt"] for c in choice["checks"]] == [0.02, 0.04]
    summary = json.loads((run / "dpd" / "summary.json").read_text())
    assert summary["dt"] == choice["dt"] and summary["steps"] == 1000
    # a numeric dt needs no timestep stage
    numeric = Pipeline(parse_scene_file(scene), run)
    assert "timestep" not in [s.name for s in numeric.stages]


def parse_scene_file(path):
    from mzdpd.config import load_scene

    return load_scene(path)


FROM_TRAJECTORY = """
[scene]
name = "from_md_atoms"
workflow = "from_trajectory"
seed = 5

[trajectory]
file = "{atoms}"
scheme = "{scheme}"
cg_cutoff = 2.4
kT = 1.0

[estimate]
potential = "fm"
compare = ["bi"]
[estimate.rdf]
bins = 40
[estimate.friction]
method = "given"
friction_parallel = 20.0

[dpd]
integrator = "shardlow"
dt = 0.02
steps = 500
equilibration_steps = 50
trajectory_interval = 0

[validate]
friction_variants = ["radial"]
sweep_integrators = ["shardlow"]
sweep_dt = [0.02]
sweep_ps = 4.0
md_fractions = [1.0]
"""


@pytest.mark.filterwarnings("ignore")
def test_from_trajectory_runs_with_openmm_unimportable(tiny_run):
    """The stored atomistic trajectory of the MD stage, mapped and taken through estimators,
    model, DPD, validation and report in a process where ``import openmm`` fails."""
    _, run = tiny_run
    folder = run.parent / "from_trajectory"
    folder.mkdir()
    scene = folder / "scene.toml"
    scene.write_text(
        FROM_TRAJECTORY.format(atoms=run / "md" / "atoms.h5md", scheme=run / "md" / "scheme.json")
    )
    script = (
        "import sys; sys.modules['openmm'] = None\n"
        "from mzdpd.cli import main\n"
        f"code = main(['run', {str(scene)!r}, '--out', {str(folder / 'run')!r}, '--quiet'])\n"
        "assert 'openmm' not in [m.split('.')[0] for m, v in sys.modules.items() if v]\n"
        "sys.exit(code)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((folder / "run" / "report" / "metrics.json").read_text())["metrics"]
    assert metrics["speedup"] is None  # the trajectory came without its MD cost
    assert np.isfinite(metrics["rdf_error"]) and np.isfinite(metrics["diffusion_rel_error"])
    assert not (folder / "run" / "friction").exists()  # the friction is given


def test_a_change_in_the_code_a_stage_runs_makes_it_stale(tmp_path, monkeypatch):
    from mzdpd.pipeline.code_version import clear_caches

    module = tmp_path / "stage_code_under_test.py"
    code = "X = 1\nY = 1\n\ndef run(context):\n    return {'x': X}\n"
    module.write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    workflow = Workflow(
        name="coded",
        description="one stage whose code is hashed",
        stages=(Stage("a", f"{module.stem}:run", config=("md.dt",)),),
        default_outputs=("a",),
    )
    pipeline = Pipeline(scene_with(), tmp_path / "run", workflow=workflow)
    pipeline.run(echo=lambda *_: None)
    assert [s.state for s in pipeline.status()] == ["done"]
    module.write_text(code.replace("Y = 1", "Y = 2"))  # code the stage does not use
    clear_caches()
    assert Pipeline(scene_with(), tmp_path / "run", workflow=workflow).status()[0].state == "done"
    module.write_text(code.replace("X = 1", "X = 2"))
    clear_caches()
    status = Pipeline(scene_with(), tmp_path / "run", workflow=workflow).status()[0]
    assert status.state == "stale" and "code changed" in status.reason


@pytest.mark.filterwarnings("ignore")
def test_best_route_runs_the_candidates_and_the_model_is_the_winner(tiny_run, tmp_path):
    """``estimate.potential = "best"`` in the mzdpd workflow: the model stage runs each
    candidate of ``estimate.compare``, writes route_selection.json, and builds the model of the
    route ``choose_route`` picks from those rows; the validation names the route and why. The
    tiny run's folder is copied, so only the stages the change touches run again."""
    import shutil

    from mzdpd.cli import main
    from mzdpd.pipeline.stages.estimate import choose_route

    scene, run = tiny_run
    best_run = tmp_path / "run"
    shutil.copytree(run, best_run)
    text = scene.read_text().replace('potential = "bi"\ncompare = ["ibi"]', "")
    text = text.replace(
        "[estimate]\n",
        '[estimate]\npotential = "best"\ncompare = ["bi", "ibi"]\nselect_ps = 10.0\n',
    )
    best_scene = tmp_path / "best.toml"
    best_scene.write_text(text)
    assert main(["run", str(best_scene), "--out", str(best_run), "--quiet"]) == 0

    selection = json.loads((best_run / "model" / "route_selection.json").read_text())
    assert [c["potential"] for c in selection["candidates"]] == ["bi", "ibi"]
    assert selection["winner"] == choose_route(selection["candidates"])[0]
    model = json.loads((best_run / "model" / MANIFEST).read_text())["summary"]
    assert model["potential"] == selection["winner"]
    validation = json.loads((best_run / "validate" / "validation.json").read_text())
    chosen = validation["metrics"]["model_potential"]
    assert chosen["value"] == selection["winner"] and chosen["chosen_by"] == "best"
    assert chosen["selection_runs"] == selection["candidates"]
    assert any(selection["reason"] in note for note in validation["notes"])
    report = json.loads((best_run / "report" / "metrics.json").read_text())
    assert report["metrics"]["model_potential"] == selection["winner"]
    # the MD, its mapping and the estimators were not redone
    for stage in ("md", "rdf", "bi", "ibi", "friction"):
        before = json.loads((run / stage / MANIFEST).read_text())
        after = json.loads((best_run / stage / MANIFEST).read_text())
        assert after == before, stage


# ---- memory (issue 15): estimate -> model -> dpd -> validate with method = "memory" ---------

TINY_MEMORY = """
[scene]
name = "tiny_memory"
workflow = "mzdpd"
seed = 5

[md]
system = "star_melt"
dt = 0.005
equilibration_steps = 300
production_steps = 2000
cg_interval = 2
atom_interval = 2000
thermo_interval = 100
checkpoint_interval = 2000
threads = 1

[md.star_melt]
n_stars = 12
arms = 3
beads_per_arm = 3

[mapping]
cg_cutoff = 2.4

[estimate]
potential = "bi"
[estimate.rdf]
bins = 40
[estimate.friction]
method = "memory"
modes = "auto"
bins = 6
max_lag_ps = 0.5

[dpd]
integrator = "shardlow"
dt = 0.02
steps = 300
equilibration_steps = 30
thermo_interval = 10
trajectory_interval = 0

[validate]
friction_variants = ["radial+transverse", "radial"]
sweep_integrators = ["shardlow"]
sweep_dt = [0.02]
sweep_ps = 2.0
md_fractions = [1.0]
"""


def _memory_outputs(run: Path) -> dict[str, np.ndarray]:
    """The physics outputs of the memory run: kernel and fit, the model's memory, both CG
    runs' observables, the side-by-side metrics."""
    import h5py

    from mzdpd.model import CGModel

    out: dict[str, np.ndarray] = {}

    def collect(prefix: str, path: Path) -> None:
        with h5py.File(path, "r") as f:
            f.visititems(
                lambda name, obj: (
                    out.__setitem__(f"{prefix}/{name}", obj[()])
                    if isinstance(obj, h5py.Dataset)
                    else None
                )
            )

    collect("kernel", run / "friction" / "memory_kernel.h5")
    collect("dpd", run / "dpd" / "observables.h5")
    collect("markovian", run / "validate" / "markovian" / "observables.h5")
    memory = CGModel.load(run / "model" / "model.h5").memory
    out["model/tau"] = memory.relaxation_times
    out["model/amplitude_parallel"] = memory.pairs[0].amplitude_parallel
    metrics = json.loads((run / "validate" / "validation.json").read_text())["metrics"]
    for side in ("memory", "markovian"):
        for key, value in metrics["memory"][side].items():
            if isinstance(value, dict):
                out[f"metrics/{side}/{key}"] = np.array(value["value"], dtype=float)
    return out


@pytest.mark.filterwarnings("ignore")
def test_memory_friction_runs_through_the_pipeline_beside_its_markovian_limit(tmp_path):
    import h5py

    from mzdpd.cli import main
    from mzdpd.model import CGModel
    from mzdpd.model.cgmodel import FORMAT_VERSION

    scene = tmp_path / "tiny_memory.toml"
    scene.write_text(TINY_MEMORY)
    run = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(run), "--quiet"]) == 0
    # the friction stage: Green–Kubo friction (the Markovian model) and the memory kernel
    assert (run / "friction" / "friction.h5").is_file()
    manifest = json.loads((run / "friction" / MANIFEST).read_text())
    assert "memory_kernel.h5" in manifest["files"]
    memory_summary = manifest["summary"]["memory"]
    assert memory_summary["n_modes"] >= 1
    assert memory_summary["sampling"]["resolved"]  # cg_interval 2: Δt_s = 0.01 ps
    assert set(memory_summary["markovian_limit"]) == {"parallel", "perpendicular"}
    # the model carries the memory, and the whole friction is in it
    model = CGModel.load(run / "model" / "model.h5")
    assert model.memory is not None and model.memory.n_modes == memory_summary["n_modes"]
    assert not model.has_friction
    with h5py.File(run / "model" / "model.h5", "r") as f:
        assert f["cgmodel"].attrs["format_version"] == FORMAT_VERSION
    # the validation: the memory model and its Markovian limit side by side
    metrics = json.loads((run / "report" / "metrics.json").read_text())["metrics"]
    rows = {(v["potential"], v["friction"]): v for v in metrics["variants"]}
    assert set(rows) == {("bi", "memory"), ("bi", "radial+transverse"), ("bi", "radial")}
    for key in (("bi", "memory"), ("bi", "radial+transverse")):
        for column in ("rdf_error", "diffusion", "diffusion_rel_error", "vacf_error", "pressure"):
            assert np.isfinite(rows[key][column]), (key, column)
    memory = metrics["memory"]
    assert memory["n_modes"] == model.memory.n_modes
    assert memory["relaxation_times_ps"] == pytest.approx(list(model.memory.relaxation_times))
    for side in ("memory", "markovian"):
        assert set(memory[side]) >= {"rdf_error", "diffusion_rel_error", "vacf_error"}
    assert memory["memory"]["diffusion_rel_error"]["value"] == pytest.approx(
        rows[("bi", "memory")]["diffusion_rel_error"]
    )
    assert memory["memory"]["diffusion_rel_error"]["value"] == pytest.approx(
        metrics["diffusion_rel_error"]
    )  # the headline is the model's own run, the memory model
    with h5py.File(run / "validate" / "curves.h5", "r") as f:
        assert {"msd", "vacf", "g"} <= set(f["cg_markovian"]) and "cg" in f
    # mzdpd export finds this run's validation and quotes the Markovian model's D error
    deck = tmp_path / "lammps"
    args = ["export", str(run / "model" / "model.h5"), "--to", "lammps", str(deck)]
    assert main([*args, "--kT", "1.0", "--dt", "0.02", "--n-beads", "12", "--density", "0.08"]) == 0
    header = (deck / "in.mzdpd").read_text().splitlines()[1]
    d_markov = memory["markovian"]["diffusion_rel_error"]["value"]
    assert (
        header.startswith("# NOTE: LAMMPS has no pairwise memory") and "Markovian limit" in header
    )
    assert f"in this run's validation was {d_markov:.3g}" in header
    # a rerun of everything after the MD is bit-identical
    first = _memory_outputs(run)
    assert main(["run", str(scene), "--out", str(run), "--quiet", "--force", "friction"]) == 0
    second = _memory_outputs(run)
    assert first.keys() == second.keys()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)


@pytest.mark.filterwarnings("ignore")
def test_volume_pressure_term_brings_the_cg_pressure_to_the_md_and_leaves_the_forces(
    tiny_run, tmp_path
):
    """``[estimate.pressure] route = "volume"``: the model stage measures the pair model's
    conservative pressure and stores Π₀ = P_MD − P_C in the model; the dpd run's conservative
    pressure is then P_MD within the runs' errors, while g(r) and D are those of the same pair
    model without the term (same seed, same forces: bit for bit)."""
    import math
    import shutil

    from mzdpd.cli import main
    from mzdpd.model import CGModel

    scene, run = tiny_run
    volume_run = tmp_path / "run"
    shutil.copytree(run, volume_run)
    text = scene.read_text().replace(
        "[dpd]\n", '[estimate.pressure]\nroute = "volume"\nsteps = 2000\n\n[dpd]\n', 1
    )
    volume_scene = tmp_path / "volume.toml"
    volume_scene.write_text(text)
    assert main(["run", str(volume_scene), "--out", str(volume_run), "--quiet"]) == 0

    record = json.loads((volume_run / "model" / "pressure_matching.json").read_text())
    model = CGModel.load(volume_run / "model" / "model.h5")
    plain = CGModel.load(run / "model" / "model.h5")
    assert record["route"] == "volume" and plain.volume_pressure == 0.0
    assert model.volume_pressure == pytest.approx(
        record["pressure_md"] - record["pressure_cg_pair_model"], rel=1e-12
    )
    metrics = json.loads((volume_run / "validate" / "validation.json").read_text())["metrics"]
    p_md, p_cg = metrics["pressure_md"], metrics["pressure_cg_conservative"]
    sigma = math.hypot(p_cg["error"], record["pressure_cg_pair_model_error"])
    assert abs(p_cg["value"] - p_md["value"]) < 4.0 * sigma + 1e-9
    assert metrics["pressure_route"]["value"] == "volume"
    before = json.loads((run / "validate" / "validation.json").read_text())["metrics"]
    assert metrics["rdf_error"] == before["rdf_error"]
    assert metrics["diffusion_cg"] == before["diffusion_cg"]
    shift = p_cg["value"] - before["pressure_cg_conservative"]["value"]
    assert shift == pytest.approx(model.volume_pressure, rel=1e-9)

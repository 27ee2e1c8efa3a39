"""The iterative memory reconstruction (IOMK; issue 15, docs/design.md §11.6): the update's
algebra, its sign in a closed loop with the engine, and the history the model stage writes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_memory_pipeline import CUTOFF, fit_and_radii, memory_model  # noqa: F401 (fixture)

from mzdpd.dpd import DPDEngine, State
from mzdpd.estimators.assemble import memory_modes_from_fit
from mzdpd.estimators.memory_correction import (
    MemoryCorrection,
    TargetDynamics,
    iomk_factor,
    iomk_update,
    running_integral,
)
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

KT = 1.0


def scaled(model: CGModel, factor: float) -> CGModel:
    """The model with every memory amplitude multiplied by ``factor``."""
    pairs = tuple(
        dataclasses.replace(
            p,
            amplitude_parallel=factor * p.amplitude_parallel,
            amplitude_perpendicular=None
            if p.amplitude_perpendicular is None
            else factor * p.amplitude_perpendicular,
        )
        for p in model.memory.pairs
    )
    return dataclasses.replace(model, memory=dataclasses.replace(model.memory, pairs=pairs))


def test_update_multiplies_the_kernel_and_keeps_it_valid(fit_and_radii):  # noqa: F811
    fit, r = fit_and_radii
    memory = memory_model(fit, r).memory
    grid = 0.005 * np.arange(31)
    # a constant factor scales every amplitude by it (the refit is exact), and keeps the τ_k
    new = iomk_update(memory, grid, np.full(grid.size, 1.5), CUTOFF)
    assert new.origin == "reconstruction" and memory.origin == "first-principles"
    np.testing.assert_array_equal(new.relaxation_times, memory.relaxation_times)
    (p0,), (p1,) = memory.pairs, new.pairs
    np.testing.assert_allclose(p1.amplitude_parallel, 1.5 * p0.amplitude_parallel, rtol=1e-9)
    np.testing.assert_allclose(
        p1.amplitude_perpendicular, 1.5 * p0.amplitude_perpendicular, rtol=1e-9
    )
    # a factor rising in time moves weight to the slow mode; the amplitudes stay >= 0 and zero
    # at the cutoff
    rising = 1.0 + grid / grid[-1]
    p2 = iomk_update(memory, grid, rising, CUTOFF).pairs[0]
    assert np.all(p2.amplitude_parallel >= 0.0) and np.all(p2.amplitude_parallel[:, -1] == 0.0)
    inside = p0.amplitude_parallel[1] > 0
    assert np.all(
        p2.amplitude_parallel[1, inside] / p0.amplitude_parallel[1, inside]
        > p2.amplitude_parallel[0, inside] / np.maximum(p0.amplitude_parallel[0, inside], 1e-300)
    )


def test_factor_is_the_ratio_of_running_integrals():
    t = np.linspace(0.0, 2.0, 401)
    c_md = 3.0 * np.exp(-t / 0.2)
    c_cg = 3.0 * np.exp(-t / 0.3)  # decays slower: moves farther, needs more friction
    np.testing.assert_allclose(running_integral(t, c_md)[-1], 0.6 * (1 - np.exp(-10)), rtol=1e-4)
    grid = np.linspace(0.0, 0.5, 11)
    f = iomk_factor(grid, t, c_cg, t, c_md)
    assert f[0] == pytest.approx(1.0)
    expect = (0.3 * (1 - np.exp(-grid[1:] / 0.3))) / (0.2 * (1 - np.exp(-grid[1:] / 0.2)))
    np.testing.assert_allclose(f[1:], expect, rtol=1e-3)
    assert np.all(np.diff(f) > 0.0)
    # the kinetic-temperature noise of C(0) cancels; a far too slow decay is clipped at 2
    np.testing.assert_allclose(iomk_factor(grid, t, 1.1 * c_cg, t, c_md), f, rtol=1e-12)
    assert iomk_factor(grid, t, 3.0 * np.exp(-t / 5.0), t, c_md).max() == 2.0


def test_correction_moves_d_toward_the_target(fit_and_radii):  # noqa: F811
    """Closed loop: the "MD" is a CG run of a memory model (the fixture's two-mode kernel, ten
    times stronger, on light beads, so that the memory dominates D); the correction starts from
    the same model with its memory cut to a third (too little friction: D too large). It must
    see G_CG > G_MD, raise the memory's friction every iteration, and bring D to the target
    (the friction near 3 times the start's). A wrong sign of the update would lower the
    friction and move D away."""
    fit, r = fit_and_radii
    pair = PairInteraction("A", "A", CUTOFF, GrootWarrenForce(25.0))
    memory = memory_modes_from_fit(fit, "A", "A", CUTOFF, radii=r)
    truth = scaled(CGModel(("A",), (5.0,), (pair,), memory=memory), 10.0)
    # thermalised by a strong Markovian bath first: the memory alone cools a random start slowly
    bath = CGModel(
        ("A",), (5.0,), (PairInteraction("A", "A", CUTOFF, GrootWarrenForce(25.0),
                                         WeightFriction(250.0), None),)
    )  # fmt: skip
    start = DPDEngine(bath, integrator="shardlow", dt=0.01, kT=KT, seed=1)
    start = start.run(State.random(truth, [60], 4.0, KT, 11), 500).state
    start.step, start.time = 0, 0.0
    grid = 0.005 * np.arange(161)  # the fixture kernel's lags
    runs = dict(
        time_grid=grid, cutoff=CUTOFF, dt=0.01, production_ps=30.0, equilibration_ps=1.0,
        max_lag_ps=3.0,
    )  # fmt: skip
    window = (0.6, 2.4)
    placeholder = TargetDynamics(grid, np.ones_like(grid), 1.0, 0.0, window)
    probe = MemoryCorrection(placeholder, KT, iterations=0, seed=4, **runs)
    d, d_err, lag, c = probe.measure(truth, start)
    target = TargetDynamics(lag, c, d, d_err, window)
    # another noise than the target's
    correction = MemoryCorrection(target, KT, iterations=6, seed=9, **runs)
    result = correction.run(scaled(truth, 1.0 / 3.0), start)
    first, last = result.iterations[0], result.iterations[-1]
    assert first.diffusion_rel_error > 3.0 * first.diffusion_rel_error_err > 0.0
    assert first.factor[0] == 1.0 and np.all(first.factor[1:] > 1.0)
    ratios = [it.friction_ratio for it in result.iterations]
    assert np.all(np.diff(ratios[:4]) > 0.0)  # up while D is far off (later: noise may dip)
    assert 2.0 < ratios[-1] < 4.5
    assert abs(last.diffusion_rel_error) < 0.3 * first.diffusion_rel_error
    assert result.chosen > 0 and result.memory.origin == "reconstruction"
    record = json.loads(json.dumps(result.record(CUTOFF)))
    assert [row["iteration"] for row in record["iterations"]] == list(range(len(result.iterations)))


def test_report_labels_the_reconstruction_and_shows_its_history(tmp_path):
    from test_validation import report_metrics

    from mzdpd.validation.report import write_report

    side = {"diffusion_rel_error": {"value": 0.1, "error": 0.05}, "vacf_error": {"value": 0.2}}
    history = [
        {"iteration": 0, "diffusion_rel_error": 0.3, "diffusion_rel_error_err": 0.05,
         "vacf_error": 0.28, "vacf_error_err": 0.01, "friction_ratio": 1.0},
        {"iteration": 1, "diffusion_rel_error": 0.04, "diffusion_rel_error_err": 0.05,
         "vacf_error": 0.21, "vacf_error_err": 0.01, "friction_ratio": 1.31},
    ]  # fmt: skip
    metrics = report_metrics()
    metrics["memory"] = {
        "n_modes": 2,
        "origin": "reconstruction",
        "relaxation_times_ps": [0.045, 0.072],
        "markovian": side,
        "memory": side,
        "reconstruction": {
            "method": "IOMK",
            "status": "converged",
            "chosen_iteration": 1,
            "baseline": {"diffusion_rel_error": 0.17, "diffusion_rel_error_err": 0.1},
            "history": history,
        },
    }
    page = write_report(tmp_path / "r", "t", metrics).markdown.read_text()
    assert "memory (reconstruction)" in page and "not the first-principles kernel" in page
    section = page[page.index("Memory reconstruction history") :]
    assert "0 (first principles)" in section and "1 ← kept" in section
    assert "Markovian limit" in section and "0.040 ± 0.050" in section
    first = dict(metrics["memory"], origin="first-principles")
    del first["reconstruction"]
    page = write_report(tmp_path / "s", "t", {**metrics, "memory": first}).markdown.read_text()
    assert "first-principles kernel" in page and "reconstruction history" not in page


@pytest.mark.filterwarnings("ignore")
def test_model_stage_writes_the_history_and_labels_the_model(tmp_path):
    """The tiny melt of the memory pipeline test, with ``[estimate.memory_correction]``: the
    model stage writes ``memory_correction.json`` (in its manifest), the model file's memory
    says where it comes from, and the history starts from the first-principles kernel."""
    import h5py
    from test_pipeline import TINY_MEMORY

    from mzdpd.cli import main
    from mzdpd.pipeline.runner import MANIFEST

    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY_MEMORY + "\n[estimate.memory_correction]\niterations = 1\nps = 20.0\n")
    run = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(run), "--until", "model", "--quiet"]) == 0
    manifest = json.loads((run / "model" / MANIFEST).read_text())
    assert "memory_correction.json" in manifest["files"]
    record = json.loads((run / "model" / "memory_correction.json").read_text())
    summary = manifest["summary"]["memory_correction"]
    assert summary["status"] == record["status"] in ("converged", "max_iterations")
    assert 1 <= len(record["iterations"]) <= 2
    first = record["iterations"][0]
    assert first["friction_ratio"] == 1.0 and first["amplitudes"]
    for row in [record["baseline"], *record["iterations"]]:
        assert np.isfinite(row["diffusion_rel_error"]) and np.isfinite(row["vacf_error"])
    model = CGModel.load(run / "model" / "model.h5")
    origin = "first-principles" if record["chosen_iteration"] == 0 else "reconstruction"
    assert model.memory.origin == origin == manifest["summary"]["memory"]["origin"]
    assert model.provenance["memory_origin"] == origin
    with h5py.File(run / "model" / "model.h5", "r") as f:
        assert f["cgmodel/memory"].attrs["origin"] == origin
    chosen = record["iterations"][record["chosen_iteration"]]["amplitudes"]
    np.testing.assert_allclose(
        model.memory.pairs[0].amplitude_parallel, chosen[model.memory.pairs[0].name]["parallel"]
    )


def test_memory_correction_keys():
    from test_config import SRC, memory_scene, refused

    from mzdpd.config import parse_scene

    mc = parse_scene(memory_scene(), SRC).estimate.memory_correction
    assert (mc.iterations, mc.ps, mc.dt) == (0, 200.0, 0.02)  # opt-in
    data = memory_scene()
    data["estimate"]["memory_correction"] = {"iterations": 3, "ps": 50.0}
    assert parse_scene(data, SRC).estimate.memory_correction.iterations == 3
    data["estimate"]["friction"]["method"] = "green_kubo"
    err = str(refused(data))
    assert err.startswith(f"{SRC}: estimate.memory_correction.iterations = 3: corrects memory")
    assert 'set method = "memory"' in err and "\n" not in err

"""The extreme scenes of configs/extreme/ (issue #6): each passes ``mzdpd check``, runs as a
``dpd`` workflow (the whole stage: model, start, engine, outputs) within seconds and shows the
physics its comment promises."""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numba
import numpy as np
import pytest

from mzdpd.cli import main
from mzdpd.config import load_scene
from mzdpd.io.h5md import read_connectivity, read_h5md
from mzdpd.model import CGModel
from mzdpd.pipeline.dpd_scene import run_dpd_scene
from mzdpd.pipeline.stages.run_report import dpd_run_report

EXTREME = Path(__file__).resolve().parents[1] / "configs" / "extreme"
SCENES = sorted(p.name for p in EXTREME.glob("*.toml"))
# The committed generator outputs were written on another machine. The generators use exactly
# rounded operations (products, quotients, sqrt, numpy's PCG64 draws), but numpy's reductions
# (a mean, a norm) may sum in another order under another SIMD dispatch, and a later edit may
# bring back a libm call (``**``, exp) that rounds differently on another CPU: a table or a start
# state that agrees to 4 ulp per entry is the same input, while a changed generator moves entries
# by far more.
ACROSS_MACHINES_ULP = 4


def assert_same_floats(fresh: np.ndarray, committed: np.ndarray) -> None:
    """Equal to ACROSS_MACHINES_ULP units in the last place, entry by entry (same shape)."""
    assert fresh.shape == committed.shape
    np.testing.assert_array_max_ulp(fresh, committed, maxulp=ACROSS_MACHINES_ULP)


pytestmark = pytest.mark.usefixtures("one_numba_thread")


def test_the_extreme_scenes_are_there():
    assert SCENES == [
        "high_friction.toml",
        "single_particle.toml",
        "steep_core.toml",
        "stiff_dimers.toml",
        "tight_box.toml",
        "zero_friction_nve.toml",
        "zero_temperature.toml",
    ]


@pytest.mark.parametrize("name", SCENES)
def test_extreme_scene_checks_and_runs(name, tmp_path, capsys, monkeypatch):
    path = EXTREME / name
    assert main(["check", str(path)]) == 0
    assert "ok (dpd workflow; stages dpd, report)" in capsys.readouterr().out
    scene = load_scene(path)
    monkeypatch.setattr(numba, "set_num_threads", lambda n: None)  # keep one thread
    summary = run_dpd_scene(scene, tmp_path, progress=False, log=lambda *a, **k: None).summary
    with h5py.File(tmp_path / "observables.h5", "r") as f:
        thermo = {k: f["thermo"][k][()] for k in f["thermo"]}
    for key in ("kinetic_energy", "potential_energy", "pressure", "momentum"):
        assert np.all(np.isfinite(thermo[key])), key
    assert summary["steps"] == scene.dpd.steps
    kT = summary["kT_kinetic"]["mean"]
    p = thermo["momentum"]
    if name != "single_particle.toml":
        assert np.abs(p).max() < 1e-10 * summary["n_particles"]
    if name in ("high_friction.toml", "steep_core.toml", "tight_box.toml"):
        assert abs(kT - 1.0) < (0.05 if name == "high_friction.toml" else 0.1), kT
    elif name == "single_particle.toml":
        assert math.isnan(kT) and summary["n_particles"] == 1
        np.testing.assert_array_equal(thermo["potential_energy"], 0.0)
        np.testing.assert_allclose(thermo["kinetic_energy"], thermo["kinetic_energy"][0])
        np.testing.assert_allclose(p, np.broadcast_to(p[0], p.shape), rtol=1e-14)
    elif name == "zero_temperature.toml":
        ke = thermo["kinetic_energy"]
        assert ke[-1] < 0.1 * ke.max() and kT < 0.2
    elif name == "stiff_dimers.toml":
        # k = 1e4 bonds: the temperature (configurational too, bonds included) and the bonds'
        # equipartition <(r - r0)^2> = k_BT/k, from the trajectory and its connectivity
        assert abs(kT - 1.0) < 0.06, kT
        assert abs(summary["kT_configurational"]["mean"] - 1.0) < 0.08, summary
        trajectory = tmp_path / "trajectory.h5md"
        bonds = read_connectivity(trajectory)["stiff"]
        assert bonds.shape == (150, 2)
        x = read_h5md(trajectory, group="trajectory").position
        d = x[:, bonds[:, 0]] - x[:, bonds[:, 1]]
        d -= 5.0 * np.rint(d / 5.0)
        stretch = np.sqrt((d * d).sum(-1)) - 0.5
        assert abs(stretch.var() / (1.0 / 1e4) - 1.0) < 0.15, stretch.var()
    elif name == "zero_friction_nve.toml":
        e = thermo["kinetic_energy"] + thermo["potential_energy"]
        assert np.abs(e - e[0]).max() / summary["n_particles"] < 5e-3  # kJ/mol per bead
    # the run report copes with every degenerate case (one particle: no temperature; k_BT = 0)
    dpd_run_report(tmp_path, tmp_path / "report", name)
    assert "k_BT kinetic" in (tmp_path / "report" / "report.html").read_text()


def test_stiff_dimer_inputs_are_what_the_generator_writes(tmp_path):
    """The committed inputs of stiff_dimers.toml equal a fresh run of make_stiff_dimers.py."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_stiff_dimers", EXTREME / "make_stiff_dimers.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    model_path, start_path = module.write(tmp_path)
    fresh, committed = CGModel.load(model_path), CGModel.load(EXTREME / "stiff_dimers_model.h5")
    assert [(b.name, b.kind, b.k, b.r0) for b in committed.bond_types] == [
        (b.name, b.kind, b.k, b.r0) for b in fresh.bond_types
    ]
    assert_same_floats(fresh.tabulate().force, committed.tabulate().force)
    a = read_h5md(start_path, group="trajectory")
    b = read_h5md(EXTREME / "stiff_dimers_start.h5md", group="trajectory")
    for key in ("position", "velocity", "box"):
        assert_same_floats(getattr(a, key), getattr(b, key))
    np.testing.assert_array_equal(a.species, b.species)
    np.testing.assert_array_equal(
        read_connectivity(start_path)["stiff"],
        read_connectivity(EXTREME / "stiff_dimers_start.h5md")["stiff"],
    )


def test_steep_core_inputs_are_what_the_generator_writes(tmp_path):
    """The committed inputs of steep_core.toml equal a fresh run of make_steep_core.py."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_steep_core", EXTREME / "make_steep_core.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    model_path, start_path = module.write(tmp_path)
    fresh, committed = CGModel.load(model_path), CGModel.load(EXTREME / "steep_core_model.h5")
    a, b = fresh.tabulate(), committed.tabulate()
    for name in ("force", "energy", "friction_parallel", "cutoff"):
        assert_same_floats(getattr(a, name), getattr(b, name))
    assert committed.bead_types == ("A",) and committed.masses == (1.0,)
    fresh_start = read_h5md(start_path, group="trajectory")
    committed_start = read_h5md(EXTREME / "steep_core_start.h5md", group="trajectory")
    for key in ("position", "velocity", "box"):
        assert_same_floats(getattr(fresh_start, key), getattr(committed_start, key))
    np.testing.assert_array_equal(fresh_start.species, committed_start.species)
    # the lattice start has no pair within the cutoff
    x = committed_start.position[0]
    d = x[:, None] - x[None]
    d -= 5.0 * np.rint(d / 5.0)
    r = np.sqrt((d * d).sum(-1))[np.triu_indices(len(x), 1)]
    assert r.min() >= 1.0 - 1e-12


def test_a_start_whose_bonds_the_model_lacks_is_refused_naming_them(tmp_path, capsys):
    """The initial state's connectivity/<name> must name bond types of the model."""
    from mzdpd.io.h5md import H5MDWriter

    start = read_h5md(EXTREME / "stiff_dimers_start.h5md", group="trajectory")
    bonds = read_connectivity(EXTREME / "stiff_dimers_start.h5md")["stiff"]
    with H5MDWriter(
        tmp_path / "start.h5md",
        n_particles=300,
        box=start.box[0],
        group="trajectory",
        store=("position", "velocity"),
        connectivity={"floppy": bonds},
    ) as w:
        w.append(0, 0.0, start.position[0], start.velocity[0])
    text = (EXTREME / "stiff_dimers.toml").read_text()
    text = text.replace('"stiff_dimers_start.h5md"', f'"{tmp_path / "start.h5md"}"')
    text = text.replace('"stiff_dimers_model.h5"', f'"{EXTREME / "stiff_dimers_model.h5"}"')
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    code = main(["run", str(scene), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "connectivity/floppy" in err[0] and "stiff" in err[0], err[0]

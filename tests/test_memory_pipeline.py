"""A memory-kernel fit as the model's memory, its Markovian limit, the model file's version and
the exporters' account of a memory model (issue 15 part 3; docs/design.md §11)."""

from __future__ import annotations

import dataclasses
import json
import warnings

import h5py
import numpy as np
import pytest

from mzdpd.estimators.assemble import markovian_limit, memory_modes_from_fit
from mzdpd.estimators.memory_kernel import fit_memory_kernel
from mzdpd.model.cgmodel import (
    FORMAT_VERSION,
    CGModel,
    GrootWarrenForce,
    ModelFileError,
    PairInteraction,
)

CUTOFF = 1.0
TAU = np.array([0.03, 0.3])


def exact_kernels(r: np.ndarray, t: np.ndarray):
    """Two modes with r-dependent amplitudes (amu ps^-2), ∥ and ⊥ different."""
    a_par = np.stack([400.0 * (1.2 - r), 60.0 * (1.0 - r) ** 2 + 5.0])
    a_perp = np.stack([150.0 * (1.1 - r), 20.0 * (1.0 - r) + 2.0])
    decay = np.exp(-t[:, None] / TAU[None, :])
    return decay @ a_par, decay @ a_perp, a_par, a_perp


@pytest.fixture(scope="module")
def fit_and_radii():
    r = np.linspace(0.1, 0.9, 8)  # the bins' mean radii
    t = 0.005 * np.arange(161)
    k_par, k_perp, _, _ = exact_kernels(r, t)
    err_par = np.full_like(k_par, 0.5)
    err_perp = np.full_like(k_perp, 0.5)
    fit = fit_memory_kernel(t, k_par, err_par, k_perp, err_perp, r, max_modes=3)
    return fit, r


def test_fit_to_memory_modes_keeps_sum_a_tau(fit_and_radii):
    fit, r = fit_and_radii
    memory = memory_modes_from_fit(fit, "A", "A", CUTOFF, radii=r)
    (pair,) = memory.pairs
    np.testing.assert_array_equal(memory.relaxation_times, fit.tau)
    # Σ_k a_k τ_k at the bins' radii is the fit's Markovian limit, to rounding
    np.testing.assert_allclose(
        memory.markovian_friction(pair, r, CUTOFF), fit.markovian_parallel, rtol=1e-12
    )
    perp = memory.relaxation_times @ pair.amplitude(r, CUTOFF, "perpendicular")
    np.testing.assert_allclose(perp, fit.markovian_perpendicular, rtol=1e-12)
    # and close to the true integral Σ a τ of the data's kernel (a clean two-mode kernel)
    _, _, a_par, _ = exact_kernels(r, np.zeros(1))
    np.testing.assert_allclose(fit.markovian_parallel, TAU @ a_par, rtol=0.02)
    # the memory vanishes at the cutoff and is never negative
    assert pair.r[-1] == CUTOFF
    assert np.all(pair.amplitude_parallel[:, -1] == 0.0)
    grid = np.linspace(0.0, 1.2, 301)
    assert np.all(pair.amplitude(grid, CUTOFF) >= 0.0)
    assert np.all(pair.amplitude(grid[grid >= CUTOFF], CUTOFF) == 0.0)


def test_modes_n_means_at_most_n():
    """``[estimate.friction] modes = n`` is a cap: the fit takes the fewest of 1 … n modes that
    fit (a clean two-mode kernel gets 2 under a cap of 3), and never more than n (1 under 1)."""
    from mzdpd.config.schema import FrictionTable

    r = np.linspace(0.1, 0.9, 8)
    t = 0.005 * np.arange(161)
    k_par, k_perp, _, _ = exact_kernels(r, t)
    err = np.full_like(k_par, 0.5)
    n_modes = {}
    for cap in (1, 3):
        modes = FrictionTable(method="memory", modes=cap).modes
        fit = fit_memory_kernel(t, k_par, err, k_perp, err, r, max_modes=modes)
        n_modes[cap] = fit.n_modes
    assert n_modes == {1: 1, 3: 2}


def memory_model(fit, r) -> CGModel:
    memory = memory_modes_from_fit(fit, "A", "A", CUTOFF, radii=r)
    pair = PairInteraction("A", "A", CUTOFF, GrootWarrenForce(25.0))
    return CGModel(("A",), (100.0,), (pair,), memory=memory)


def test_markovian_limit_has_friction_sum_a_tau(fit_and_radii):
    fit, r = fit_and_radii
    model = memory_model(fit, r)
    limit = markovian_limit(model)
    assert limit.memory is None and model.memory is not None
    (pair,) = limit.pairs
    np.testing.assert_allclose(
        pair.friction_parallel.friction(r, CUTOFF), fit.markovian_parallel, rtol=1e-12
    )
    np.testing.assert_allclose(
        pair.friction_perpendicular.friction(r, CUTOFF), fit.markovian_perpendicular, rtol=1e-12
    )
    assert pair.friction_parallel.friction(np.array([CUTOFF]), CUTOFF)[0] == 0.0
    assert "markovian_limit_of_memory" in limit.provenance
    # the same potential keeps its volume term (an export of the limit reports the model's P)
    with_volume = markovian_limit(dataclasses.replace(model, volume_pressure=3.5))
    assert with_volume.volume_pressure == 3.5 and with_volume.memory is None
    no_memory = CGModel(("A",), (100.0,), model.pairs)
    assert markovian_limit(no_memory) is no_memory


def test_model_file_version_two_only_with_memory(fit_and_radii, tmp_path):
    fit, r = fit_and_radii
    model = memory_model(fit, r)
    with_memory = model.save(tmp_path / "memory.h5")
    without = CGModel(("A",), (100.0,), model.pairs).save(tmp_path / "plain.h5")
    with h5py.File(with_memory, "r") as f:
        assert f["cgmodel"].attrs["format_version"] == FORMAT_VERSION == 2
    with h5py.File(without, "r") as f:
        assert f["cgmodel"].attrs["format_version"] == 1  # readable as before
    back = CGModel.load(with_memory)
    np.testing.assert_array_equal(back.memory.relaxation_times, model.memory.relaxation_times)
    np.testing.assert_array_equal(
        back.memory.pairs[0].amplitude_parallel, model.memory.pairs[0].amplitude_parallel
    )
    assert CGModel.load(without).memory is None
    assert back.memory.origin == "first-principles"
    # a reconstruction says so in the file, and reads back as one
    rebuilt = dataclasses.replace(
        model, memory=dataclasses.replace(model.memory, origin="reconstruction")
    )
    path = rebuilt.save(tmp_path / "reconstruction.h5")
    with h5py.File(path, "r") as f:
        assert f["cgmodel/memory"].attrs["origin"] == "reconstruction"
    assert CGModel.load(path).memory.origin == "reconstruction"
    with h5py.File(with_memory, "r+") as f:
        f["cgmodel"].attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(ModelFileError, match=r"format version 3; this mzdpd .* reads versions 1"):
        CGModel.load(with_memory)


def test_lammps_export_of_a_memory_model_is_its_markovian_limit(fit_and_radii, tmp_path):
    from mzdpd.export.lammps import export_lammps

    fit, r = fit_and_radii
    model = memory_model(fit, r)
    run = {"kT": 1.0, "dt": 0.01, "steps": 10, "seed": 3, "n_beads": 50, "density": 3.0}
    mem = export_lammps(model, tmp_path / "memory", markovian_diffusion_error=0.42, **run)
    ref = export_lammps(markovian_limit(model), tmp_path / "limit", **run)
    assert len(mem.notes) == 1 and not ref.notes
    note = mem.notes[0]
    assert "exported as its Markovian limit gamma = sum_k a_k tau_k" in note
    assert "in this run's validation was 0.42" in note
    script = (tmp_path / "memory" / "in.mzdpd").read_text().splitlines()
    assert script[1] == f"# NOTE: {note}"
    assert json.loads(mem.summary_file.read_text())["notes"] == [note]
    # the friction written is that of the Markovian limit
    assert mem.pair_style == ref.pair_style
    assert [(p.gamma, p.gamma_perp, p.s, p.s_perp) for p in mem.pairs] == [
        (p.gamma, p.gamma_perp, p.s, p.s_perp) for p in ref.pairs
    ]
    assert mem.pairs[0].gamma > 0.0
    unknown = export_lammps(model, tmp_path / "unknown", **run)
    assert "no validation of this model was found" in unknown.notes[0]


def test_openmm_export_of_a_memory_model_says_so(fit_and_radii, tmp_path):
    pytest.importorskip("openmm")
    from mzdpd.export.openmm import export_openmm

    fit, r = fit_and_radii
    model = memory_model(fit, r)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # γ⊥ is not exported to OpenMM (its own warning)
        result = export_openmm(
            model,
            tmp_path / "system.xml",
            kT=1.0,
            dt=0.01,
            n_beads=50,
            density=3.0,
            markovian_diffusion_error=0.1,
            memory_diffusion_error=0.02,
        )
    (note,) = result.notes
    assert note.startswith("OpenMM has no pairwise memory") and "(the memory model's 0.02)" in note
    assert result.friction and result.friction[0].pair == "A-A"
    metadata = json.loads(result.metadata.read_text())
    assert metadata["notes"] == [note]
    assert result.script.read_text().splitlines()[1] == f"# NOTE: {note}"

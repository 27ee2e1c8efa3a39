"""Tests of mzdpd.estimators: RDF from CG files, Boltzmann inversion and force matching.

Physics that can fail: an ideal gas gives g = 1 and a flat potential within the errors; the
inversion of an analytic g = exp(−U/kT) recovers U (Groot–Warren exactly, core included);
empty bins never give NaN/inf; force matching of DPD forces recovers a(1 − r/r_c) exactly from
conservative forces and within its error bars with the dissipative and random forces added.
"""

from __future__ import annotations

import warnings

import numba
import numpy as np
import pytest
from scipy.interpolate import BSpline

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators import (
    EstimatorError,
    EstimatorWarning,
    ForceMatching,
    boltzmann_inversion,
    force_matching_from_h5md,
    rdf_from_h5md,
    to_pair_interaction,
)
from mzdpd.io.h5md import H5MDWriter
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

A, GAMMA, RC, KT = 25.0, 4.5, 1.0, 1.0


def gw_force(r):
    return A * (1.0 - r / RC)


def gw_potential(r):
    return 0.5 * A * RC * (1.0 - r / RC) ** 2


def write_cg(path, positions, box, *, types=None, names=None, forces=None, molecule=None):
    """A CG H5MD file like the offline mapper's: frames (T, N, 3), optional forces."""
    n = positions.shape[1]
    store = ("position", "force") if forces is not None else ("position",)
    with H5MDWriter(
        path,
        n_particles=n,
        box=box,
        group="trajectory",
        species=types,
        species_names=names,
        store=store,
    ) as w:
        if molecule is not None:
            w.write_extra("mapping/molecule_of_bead", molecule)
        for t in range(positions.shape[0]):
            w.append(t, 0.1 * t, positions[t], force=None if forces is None else forces[t])
    return path


# ---------------------------------------------------------------------------------------------
# RDF and Boltzmann inversion
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ideal_file(tmp_path_factory):
    """Two-bead molecules (A at a uniform random point, B 0.35 nm away in a random direction)."""
    rng = np.random.default_rng(11)
    n_mol, box, frames = 300, np.full(3, 6.0), 12
    pos = np.empty((frames, 2 * n_mol, 3))
    for t in range(frames):
        a = rng.random((n_mol, 3)) * box
        d = rng.normal(size=(n_mol, 3))
        d *= 0.35 / np.linalg.norm(d, axis=1)[:, None]
        pos[t, 0::2], pos[t, 1::2] = a, a + d
    types = np.tile([0, 1], n_mol)
    molecule = np.repeat(np.arange(n_mol), 2)
    path = tmp_path_factory.mktemp("rdf") / "ideal.h5md"
    return write_cg(path, pos, box, types=types, names=["A", "B"], molecule=molecule)


def test_rdf_of_ideal_molecules_is_one_and_exclusion_comes_from_the_file(ideal_file):
    rdf = rdf_from_h5md(ideal_file, r_max=2.5, n_bins=25, n_blocks=4)
    assert rdf.type_names == ("A", "B") and rdf.molecule_source == "file"
    assert rdf.n_frames == 12 and rdf.n_blocks == 4 and rdf.g.shape == (2, 2, 25)
    shell = 4 * np.pi / 3 * np.diff(rdf.edges**3)
    for a, b, pairs in (
        ("A", "A", 300 * 299 / 2),
        ("A", "B", 300 * 299),
        ("B", "B", 300 * 299 / 2),
    ):
        r, g, err = rdf.pair(a, b)
        far = r > 0.5
        # Poisson counting: σ_g = 1 / √(expected pairs in the shell over all frames)
        poisson = 1.0 / np.sqrt(12 * pairs * shell / 216.0)
        assert np.all(np.abs(g - 1.0)[far] < 5.0 * poisson[far])
        assert np.all(err[far] > 0.0)  # block errors agree with the scatter about 1
        assert 0.3 < np.median(np.abs(g - 1.0)[far] / err[far]) < 1.5
    # without the exclusion the bonded partner shows up in the bin of 0.35 nm: ~300 pairs per
    # frame on top of the ~64 of an ideal gas
    full = rdf_from_h5md(ideal_file, r_max=2.5, n_bins=25, exclude_same_molecule=False)
    assert full.molecule_source == "none"
    k = 3  # bin [0.3, 0.4)
    assert full.g[0, 1, k] == pytest.approx(rdf.g[0, 1, k] + 300 / 64.6, rel=0.05)
    np.testing.assert_allclose(full.g[0, 0], rdf.g[0, 0])  # A–A pairs are all intermolecular


def test_rdf_refuses_r_max_of_half_the_box(ideal_file):
    with pytest.raises(
        EstimatorError, match=r"r_max = 3\.2 nm.*half the smallest box edge \(3 nm\)"
    ):
        rdf_from_h5md(ideal_file, r_max=3.2, n_bins=10)


def test_ideal_gas_boltzmann_inversion_is_flat_within_noise(ideal_file):
    rdf = rdf_from_h5md(ideal_file, r_max=2.5, n_bins=25, n_blocks=4)
    r, g, err = rdf.pair("A", "A")
    with warnings.catch_warnings():
        warnings.simplefilter("error", EstimatorWarning)  # g(r_c) = 1: no warning
        table = boltzmann_inversion(r, g, err, KT, cutoff=2.0)
    data = table.r >= table.valid_from
    assert table.valid_from < 0.5
    assert np.all(np.abs(table.potential[data]) <= 5.0 * table.potential_error[data] + 0.02)
    assert np.all(np.isfinite(table.potential)) and np.all(np.isfinite(table.force))
    assert table.r[0] == 0.0 and table.r[-1] == 2.0 and table.potential[-1] == 0.0
    assert abs(table.g_at_cutoff - 1.0) < 3.0 * table.g_at_cutoff_error


def test_boltzmann_inversion_of_groot_warren_is_exact_core_included():
    dr = 0.02
    r = np.arange(0.5 * dr, 1.5, dr)
    u = np.where(r < RC, gw_potential(r), 0.0)
    g = np.exp(-u / KT)  # g(0) = e^-12.5: the core below g = 1e-3 is extrapolated
    with warnings.catch_warnings():
        warnings.simplefilter("error", EstimatorWarning)  # g = 1 at r_c within 1%
        table = boltzmann_inversion(r, g, 0.01 * g, KT, cutoff=RC)
    assert 0.2 < table.valid_from < 0.3
    assert table.method == "boltzmann_inversion" and table.r[0] == 0.0
    # the linear force continuation reproduces the Groot–Warren core exactly
    np.testing.assert_allclose(table.potential, gw_potential(table.r), atol=5e-3)
    inner = table.r < RC - 2 * dr
    np.testing.assert_allclose(table.force[inner], gw_force(table.r[inner]), atol=1e-6)
    assert abs(table.force[0] - A) < 1e-6


def test_boltzmann_inversion_of_noisy_soft_gaussian_is_within_errors():
    rng = np.random.default_rng(3)
    dr, amp, width, rc = 0.02, 3.0, 0.3, 1.4
    r = np.arange(0.5 * dr, 1.6, dr)
    u_true = amp * np.exp(-(r**2) / (2 * width**2))
    g_true = np.exp(-u_true / KT)
    err = 0.01 * g_true
    g = g_true + err * rng.normal(size=r.size)
    table = boltzmann_inversion(r, g, err, KT, cutoff=rc)
    assert table.valid_from == pytest.approx(r[0])  # g(0) = e^-3 is reliable everywhere
    u_ref = np.interp(table.r, r, u_true) - amp * np.exp(-(rc**2) / (2 * width**2))
    data = (table.r >= table.valid_from) & (table.r < rc)
    # shift error ~ one bin's error: allow it on top of the per-bin errors
    dev = np.abs(table.potential - u_ref)[data]
    assert np.all(dev < 4.0 * table.potential_error[data] + 0.03)
    assert np.median(dev / table.potential_error[data]) < 1.5


def test_empty_bins_give_a_finite_smooth_repulsive_core():
    dr = 0.025
    r = np.arange(0.5 * dr, 2.0, dr)
    g = np.exp(-((0.4 / r) ** 12)) * (1.0 + 0.2 * np.exp(-(((r - 0.45) / 0.1) ** 2)))
    g[r < 0.3] = 0.0  # no pair ever seen
    g[3] = 2e-3  # an isolated noisy count inside the core
    err = 0.02 * np.sqrt(g) + 1e-4
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # never log(0) or 0/0
        table = boltzmann_inversion(r, g, err, KT, cutoff=1.5, taper=0.1)
    assert np.all(np.isfinite(table.potential)) and np.all(np.isfinite(table.force))
    assert table.valid_from > 0.3
    core = table.r < table.valid_from
    assert core.sum() >= 12  # r = 0 and the empty and isolated bins
    f_core = table.force[core]
    assert np.all(np.diff(f_core) <= 1e-12) and f_core[0] > 0.0  # rises towards r = 0
    assert np.all(np.diff(table.potential[core]) < 0.0)  # U falls with r: repulsive
    assert table.force[-1] == 0.0 and table.potential[-1] == 0.0  # tapered to zero at r_c
    assert any("repulsive core" in note for note in table.notes)


def test_cutoff_inside_the_structure_warns():
    dr = 0.02
    r = np.arange(0.5 * dr, 3.0, dr)
    g = 1.0 + 0.3 * np.cos(2 * np.pi * r / 0.8) * np.exp(-r / 2.0)  # structured up to 3 nm
    g *= np.exp(-((0.3 / r) ** 12))  # and an excluded core
    with pytest.warns(EstimatorWarning, match=r"g near the cutoff 1\.6 nm"):
        table = boltzmann_inversion(r, g, np.full(r.size, 1e-3), KT, cutoff=1.6)
    assert len(table.warnings) == 1 and table.g_at_cutoff > 1.1


def test_boltzmann_inversion_refuses_a_cutoff_in_empty_bins():
    r = np.arange(0.05, 2.0, 0.1)
    g = np.where(r < 1.0, 0.0, 1.0)
    with pytest.raises(EstimatorError, match=r"not reliably positive at the cutoff 0\.8 nm"):
        boltzmann_inversion(r, g, np.zeros_like(g), KT, cutoff=0.8)


def test_to_pair_interaction_reproduces_the_table():
    dr = 0.02
    r = np.arange(0.5 * dr, 1.5, dr)
    g = np.exp(-np.where(r < RC, gw_potential(r), 0.0) / KT)
    table = boltzmann_inversion(r, g, 0.01 * g, KT, cutoff=RC)
    pair = to_pair_interaction(table, "A", "A", friction_parallel=WeightFriction(GAMMA))
    model = CGModel(("A",), (1.0,), (pair,))
    assert pair.cutoff == RC and pair.friction_parallel.gamma == GAMMA
    tables = model.tabulate(501)
    grid = np.linspace(0.0, RC, 501)
    # the engine's table is the BI force, linear in between points, and U = ∫ f agrees with
    # the BI potential
    np.testing.assert_allclose(
        tables.force[0, :-2], np.interp(grid[:-1], table.r, table.force), atol=1e-12
    )
    np.testing.assert_allclose(tables.energy[0, :-1], gw_potential(grid), atol=5e-3)
    np.testing.assert_allclose(
        tables.energy[0, :-1], np.interp(grid, table.r, table.potential), atol=2e-3
    )


# ---------------------------------------------------------------------------------------------
# Force matching
# ---------------------------------------------------------------------------------------------


def _dense_normal_equations(fm, pos, box, types, forces):
    """AᵀA, Aᵀb from the dense design matrix built with scipy's B-spline design matrix."""
    n, nb = pos.shape[0], fm.n_basis
    design = np.zeros((3 * n, fm.n_coefficients))
    for i in range(n):
        d = pos[i] - pos
        d -= box * np.rint(d / box)
        r = np.linalg.norm(d, axis=1)
        for j in np.flatnonzero((r < fm.cutoff) & (r > 0.0)):
            p = fm.pair_index[types[i], types[j]]
            b = BSpline.design_matrix([max(r[j], fm.r_min)], np.asarray(fm.knots), fm.degree)
            design[3 * i : 3 * i + 3, p * nb : (p + 1) * nb] += np.outer(d[j] / r[j], b.toarray())
    return design.T @ design, design.T @ forces.ravel()


def test_fm_kernel_matches_the_dense_design_matrix_for_any_thread_count(monkeypatch):
    import mzdpd.estimators.force_matching as force_matching

    rng = np.random.default_rng(5)
    n, box = 80, np.array([3.0, 3.2, 3.5])
    pos = rng.random((n, 3)) * box
    types = rng.integers(0, 2, n)
    forces = rng.normal(size=(n, 3))
    results = []
    # the threaded kernel at 1 and all threads, then the serial one small frames take
    for serial_below, threads in ((0, 1), (0, numba.config.NUMBA_NUM_THREADS), (n + 1, 1)):
        monkeypatch.setattr(force_matching, "SERIAL_BELOW", serial_below)
        numba.set_num_threads(threads)
        fm = ForceMatching(["A", "B"], 1.2, 6, r_min=0.1)
        fm.accumulate(pos, box, types, forces)
        results.append(fm._blocks.total.copy())
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert np.array_equal(results[0], results[1])  # bit-identical
    assert np.array_equal(results[0], results[2])
    ata, atb, btb, n_rows = fm._unpack(results[0])
    ref_ata, ref_atb = _dense_normal_equations(fm, pos, box, types, forces)
    np.testing.assert_allclose(ata, ref_ata, atol=1e-12)
    np.testing.assert_allclose(atb, ref_atb, atol=1e-12)
    assert btb == pytest.approx((forces**2).sum()) and n_rows == 3 * n


class _Keep:
    interval = 4

    def __init__(self):
        self.states = []

    def sample(self, state):
        self.states.append(state.copy())


@pytest.fixture(scope="module")
def gw_frames():
    """20 states of an equilibrated Groot–Warren fluid (1000 beads, ρ = 3, a = 25, γ = 4.5)."""
    model = CGModel(
        ("A",), (1.0,), (PairInteraction("A", "A", RC, GrootWarrenForce(A), WeightFriction(GAMMA)),)
    )
    box = (1000 / 3.0) ** (1 / 3)
    engine = DPDEngine(model, integrator="shardlow", dt=0.04, kT=KT, seed=3)
    state = engine.run(State.random(model, [1000], box, KT, seed=7), 100).state
    keep = _Keep()
    engine.run(state, 80, samplers=[keep])
    return model, engine, keep.states


def test_force_matching_recovers_groot_warren_exactly_from_conservative_forces(gw_frames):
    _, engine, states = gw_frames
    fm = ForceMatching(["A"], RC, 11)
    for s in states:
        fm.accumulate(s.positions, s.box, s.types, engine.forces(s))  # shardlow: F^C only
    with pytest.warns(EstimatorWarning, match=r"on \[0, 0\.1\] nm had no samples and were dropped"):
        res = fm.solve(n_blocks=5)  # no pair below 0.1 nm: the first basis function is empty
    p = res.pair("A", "A")
    t = p.table
    assert not p.kept_basis[0] and p.kept_basis[1:].all()
    assert res.error_method == "jackknife" and res.n_frames == 20
    assert res.residual_rms < 1e-6 * res.force_rms
    assert p.sampled_range[0] < 0.3 and p.sampled_range[1] > 0.99 and p.n_samples > 1e5
    # exact on the whole grid: the core continuation of a linear force is the force itself
    np.testing.assert_allclose(t.force, gw_force(t.r), atol=1e-8)
    np.testing.assert_allclose(t.potential, gw_potential(t.r), atol=1e-8)
    assert np.all(t.force_error < 1e-8)


def test_force_matching_recovers_the_conservative_force_through_dpd_noise(gw_frames):
    model, _, states = gw_frames
    # velocity-Verlet forces include F^D and F^R. The noise seed must differ from the run's:
    # the counter-based ξ_ij of step s also drove the Shardlow sweep of step s, so with the same
    # seed the random force would be correlated with the positions it produced.
    vv = DPDEngine(model, integrator="vv", dt=0.04, kT=KT, seed=1234)
    fm = ForceMatching(["A"], RC, 11)
    for s in states:
        fm.accumulate(s.positions, s.box, s.types, vv.forces(s))
    with pytest.warns(EstimatorWarning, match="dropped"):
        res = fm.solve(n_blocks=10)
    t = res.table("A", "A")
    assert res.residual_rms > 0.5 * res.force_rms  # the noise is there
    data = t.r >= t.valid_from
    z = (t.force - gw_force(t.r))[data] / t.force_error[data]
    assert np.all(np.abs(z) < 5.0)
    assert 0.3 < np.median(np.abs(z)) < 1.6  # errors neither too small nor too large
    assert np.max(t.force_error[data]) < 0.1 * A


def test_force_matching_from_h5md_with_and_without_forces(gw_frames, tmp_path):
    _, engine, states = gw_frames
    pos = np.array([s.positions for s in states[:6]])
    frc = np.array([engine.forces(s) for s in states[:6]])
    box = states[0].box
    with_forces = write_cg(tmp_path / "cg.h5md", pos, box, forces=frc)
    res = force_matching_from_h5md(with_forces, RC, 6, n_blocks=3)
    t = res.table("0", "0")
    np.testing.assert_allclose(t.force, gw_force(t.r), atol=1e-8)
    no_forces = write_cg(tmp_path / "positions_only.h5md", pos, box)
    with pytest.raises(EstimatorError, match=r"positions_only\.h5md: has no .*force matching"):
        force_matching_from_h5md(no_forces, RC, 6)


def _hard_core_frames(n_frames, rng, n=150, edge=4.0, d_min=0.4):
    """Random sequential addition (no pair closer than d_min), forces 10 (1 − r/1.2)²."""
    box = np.full(3, edge)
    frames = []
    for _ in range(n_frames):
        pos = np.empty((0, 3))
        while pos.shape[0] < n:
            x = rng.random(3) * box
            d = pos - x
            d -= box * np.rint(d / box)
            if not np.any(np.einsum("ij,ij->i", d, d) < d_min**2):
                pos = np.vstack([pos, x])
        d = pos[:, None, :] - pos[None, :, :]
        d -= box * np.rint(d / box)
        r = np.linalg.norm(d, axis=-1)
        np.fill_diagonal(r, np.inf)
        f = np.where(r < 1.2, 10.0 * (1.0 - r / 1.2) ** 2, 0.0)
        frames.append((pos, box, (f / r)[:, :, None] * d))
    return [(p, b, fd.sum(axis=1)) for p, b, fd in frames]


def test_nearly_singular_basis_warns_and_stays_finite():
    rng = np.random.default_rng(8)
    fm = ForceMatching(["A"], 1.2, 25)  # knots every 0.05 nm from 0; no pair below 0.4 nm
    types = np.zeros(150, dtype=np.int64)
    for pos, box, forces in _hard_core_frames(6, rng):
        fm.accumulate(pos, box, types, forces)
    with pytest.warns(EstimatorWarning, match=r"basis functions on \[0, 0\.4.*dropped"):
        res = fm.solve(n_blocks=3)
    p = res.pair("A", "A")
    t = p.table
    assert (
        p.sampled_range[0] >= 0.4 - 1e-9 and not p.kept_basis[:5].any() and p.kept_basis[-10:].all()
    )
    for a in (t.force, t.potential, t.force_error, t.potential_error, p.coefficients):
        assert np.all(np.isfinite(a))
    assert t.valid_from >= 0.4 - 1e-9
    data = t.r >= t.valid_from
    f_true = 10.0 * (1.0 - t.r / 1.2) ** 2
    assert np.max(np.abs(t.force - f_true)[data]) < 0.05
    core = ~data
    assert np.all(np.diff(t.force[core]) <= 1e-12) and np.isfinite(t.force[0])
    assert t.force[0] >= t.force[data][0] > 0.0


def test_force_matching_refuses_a_cutoff_of_half_the_box():
    fm = ForceMatching(["A"], 1.5, 5)
    with pytest.raises(EstimatorError, match=r"cutoff 1\.5 nm .*half the smallest box edge"):
        fm.accumulate(np.zeros((4, 3)), np.full(3, 2.9), np.zeros(4, int), np.zeros((4, 3)))


def test_too_few_frames_for_the_jackknife_fall_back_to_residual_errors():
    rng = np.random.default_rng(9)
    fm = ForceMatching(["A"], 1.2, 9, r_min=0.3)
    types = np.zeros(150, dtype=np.int64)
    for pos, box, forces in _hard_core_frames(2, rng):
        fm.accumulate(pos, box, types, forces + rng.normal(scale=0.5, size=forces.shape))
    with pytest.warns(EstimatorWarning, match="residual variance"):
        res = fm.solve(n_blocks=5)
    t = res.table("A", "A")
    assert res.error_method == "residual" and res.n_blocks == 0
    data = t.r >= t.valid_from
    assert np.all(t.force_error[data] > 0.0) and np.all(np.isfinite(t.force_error))
    z = (t.force - 10.0 * (1.0 - t.r / 1.2) ** 2)[data] / t.force_error[data]
    assert np.max(np.abs(z)) < 5.0  # independent noise: the residual errors are right

"""OpenMM systems of docs/design.md §3 (issue 3): builds, force fields, parameter read-back and the
finite-difference virial pressure, on tiny systems with the double-precision Reference
platform."""

from __future__ import annotations

import json
import math

import numpy as np
import openmm
import pytest

from mzdpd.md.pressure import VirialPressure, virial_pressure
from mzdpd.md.systems import (
    FENE_K,
    FENE_R0,
    WCA_CUTOFF,
    build_neopentane,
    build_star_melt,
    nonbonded_parameters,
    pairs_within,
)
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

STAR = {"n_stars": 4, "arms": 3, "beads_per_arm": 3, "density": 0.85}
NEO = {"n_molecules": 125, "temperature": 250.0, "density_kg_m3": 600.0}


@pytest.fixture(scope="module")
def melt():
    return build_star_melt(seed=11, **STAR)


@pytest.fixture(scope="module")
def neo():
    return build_neopentane(seed=5, **NEO)


def reference_context(md, positions=None):
    ctx = openmm.Context(
        md.system, openmm.VerletIntegrator(0.001), openmm.Platform.getPlatformByName("Reference")
    )
    ctx.setPositions(md.positions if positions is None else positions)
    return ctx


def bond_vectors(md, x=None):
    x = md.positions if x is None else x
    d = x[md.bonds[:, 0]] - x[md.bonds[:, 1]]
    return d - md.box * np.round(d / md.box)


# ---- star melt -----------------------------------------------------------------------------


def test_star_melt_topology_and_counts(melt):
    f, n, stars = STAR["arms"], STAR["beads_per_arm"], STAR["n_stars"]
    per = 1 + f * n
    assert melt.n_atoms == stars * per == melt.system.getNumParticles()
    assert melt.topology.getNumAtoms() == melt.n_atoms
    assert melt.bonds.shape == (stars * f * n, 2)
    assert melt.topology.getNumBonds() == len(melt.bonds)
    assert melt.n_molecules == stars
    np.testing.assert_array_equal(np.bincount(melt.molecule_of_atom), [per] * stars)
    np.testing.assert_array_equal(melt.arm_of_atom[:per], [-1, 0, 0, 0, 1, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(melt.masses, 1.0)
    np.testing.assert_allclose(melt.box, (melt.n_atoms / 0.85) ** (1 / 3), rtol=1e-14)
    assert melt.kT == 1.0 and melt.kind == "star_melt" and melt.pressure_scaling == "atomic"
    assert json.loads(json.dumps(melt.description))["n_atoms"] == melt.n_atoms
    # bonds: core - first bead of each arm, then along the arm; all within one molecule
    assert np.all(
        melt.molecule_of_atom[melt.bonds[:, 0]] == melt.molecule_of_atom[melt.bonds[:, 1]]
    )
    np.testing.assert_array_equal(melt.bonds[:4], [[0, 1], [1, 2], [2, 3], [0, 4]])
    nb = next(f for f in melt.system.getForces() if isinstance(f, openmm.NonbondedForce))
    assert nb.getNonbondedMethod() == openmm.NonbondedForce.CutoffPeriodic
    assert not nb.getUseDispersionCorrection() and not nb.getUseSwitchingFunction()
    assert nb.getNumExceptions() == 0
    assert nb.getCutoffDistance().value_in_unit(openmm.unit.nanometer) == WCA_CUTOFF


def test_star_melt_is_overlap_free_with_bonds_below_r0(melt):
    i, _, _ = pairs_within(melt.positions, melt.box, 0.8)
    assert i.size == 0  # no pair (bonded or not) closer than 0.8 σ
    r = np.linalg.norm(bond_vectors(melt), axis=1)
    assert r.max() < FENE_R0 and r.min() > 0.8
    # molecules whole: the unwrapped bond vectors are the minimum-image ones
    raw = melt.positions[melt.bonds[:, 0]] - melt.positions[melt.bonds[:, 1]]
    np.testing.assert_allclose(raw, bond_vectors(melt), atol=1e-12)
    u = reference_context(melt).getState(getEnergy=True).getPotentialEnergy()
    assert math.isfinite(u.value_in_unit(openmm.unit.kilojoule_per_mole))


def test_star_melt_seed_determinism(melt):
    again = build_star_melt(seed=11, **STAR)
    np.testing.assert_array_equal(again.positions, melt.positions)
    other = build_star_melt(seed=12, **STAR)
    assert not np.array_equal(other.positions, melt.positions)


def test_star_melt_energy_is_wca_plus_fene(melt):
    """The model energy (OpenMM + shift) against the formulas of docs/design.md §3, in numpy."""
    x, box = melt.positions, melt.box
    _, _, d = pairs_within(x, box, WCA_CUTOFF)
    r2 = np.einsum("ij,ij->i", d, d)
    s6 = r2**-3
    wca = np.sum(4.0 * (s6 * s6 - s6) + 1.0)
    b2 = np.einsum("ij,ij->i", bond_vectors(melt), bond_vectors(melt))
    fene = np.sum(-0.5 * FENE_K * FENE_R0**2 * np.log(1.0 - b2 / FENE_R0**2))
    ctx = reference_context(melt)
    assert melt.potential_energy(ctx) == pytest.approx(wca + fene, rel=1e-12)


@pytest.mark.parametrize("which", ["melt", "neo"])
def test_forces_are_minus_energy_gradient(which, request):
    md = request.getfixturevalue(which)
    atom = 7 if which == "melt" else 6  # a CH3 (angle, LJ) in neopentane
    ctx = reference_context(md)
    f = ctx.getState(getForces=True).getForces(asNumpy=True)[atom]
    f = f.value_in_unit(openmm.unit.kilojoule_per_mole / openmm.unit.nanometer)
    h = 1e-5
    grad = np.empty(3)
    for k in range(3):
        u = []
        for s in (h, -h):
            x = md.positions.copy()
            x[atom, k] += s
            ctx.setPositions(x)
            u.append(md.potential_energy(ctx))
        grad[k] = (u[0] - u[1]) / (2 * h)
    assert np.abs(f).max() > 1.0  # a non-trivial check
    np.testing.assert_allclose(f, -grad, rtol=1e-6, atol=1e-6 * np.abs(f).max())


# ---- neopentane ----------------------------------------------------------------------------


def test_neopentane_geometry_masses_density(neo):
    n = NEO["n_molecules"]
    assert neo.n_atoms == 5 * n and neo.n_molecules == n and neo.kind == "neopentane"
    assert json.loads(json.dumps(neo.description))["n_molecules"] == n
    np.testing.assert_allclose(neo.masses[:5], [12.011, 15.035, 15.035, 15.035, 15.035])
    masses = [neo.system.getParticleMass(i).value_in_unit(openmm.unit.dalton) for i in range(5)]
    np.testing.assert_allclose(masses, neo.masses[:5])
    rho = neo.masses.sum() / 6.02214076e23 * 1e-3 / (neo.volume * 1e-27)  # kg/m³
    assert rho == pytest.approx(600.0, rel=1e-12)
    assert neo.system.getNumConstraints() == 4 * n and neo.pressure_scaling == "molecular"
    np.testing.assert_allclose(np.linalg.norm(bond_vectors(neo), axis=1), 0.154, atol=1e-12)
    x = neo.positions.reshape(n, 5, 3)
    arms = x[:, 1:] - x[:, :1]
    for a in range(4):
        for b in range(a + 1, 4):
            c = np.einsum("ij,ij->i", arms[:, a], arms[:, b]) / 0.154**2
            np.testing.assert_allclose(np.degrees(np.arccos(c)), 109.47, atol=0.002)
    assert neo.kT == pytest.approx(250.0 * BOLTZMANN_KJ_PER_MOL_K)
    # no intermolecular overlaps
    i, j, d = pairs_within(neo.positions, neo.box, 0.6, neo.nonbonded.exclusions)
    s, _ = neo.nonbonded.mixed(i, j)
    assert np.all(np.linalg.norm(d, axis=1) > 0.8 * s)
    angles = next(f for f in neo.system.getForces() if isinstance(f, openmm.HarmonicAngleForce))
    assert angles.getNumAngles() == 6 * n
    _, _, _, theta0, k = angles.getAngleParameters(0)
    assert math.degrees(theta0.value_in_unit(openmm.unit.radian)) == pytest.approx(109.47, abs=2e-3)
    assert k.value_in_unit(openmm.unit.kilojoule_per_mole / openmm.unit.radian**2) == (
        pytest.approx(62500.0 * BOLTZMANN_KJ_PER_MOL_K)
    )


# ---- non-bonded parameters -----------------------------------------------------------------


def test_nonbonded_parameters_star_melt(melt):
    nb = nonbonded_parameters(melt.system)
    assert nb.kind == "wca" and nb.shifted
    np.testing.assert_array_equal(nb.sigma, 1.0)
    np.testing.assert_array_equal(nb.epsilon, 1.0)
    assert nb.cutoff == WCA_CUTOFF
    assert nb.exclusions.shape == (0, 2)


def test_nonbonded_parameters_neopentane(neo):
    nb = neo.nonbonded
    assert nb.kind == "lj" and not nb.shifted and nb.cutoff == 1.4
    kB = BOLTZMANN_KJ_PER_MOL_K
    np.testing.assert_allclose(nb.sigma[:5], [0.64, 0.375, 0.375, 0.375, 0.375])
    np.testing.assert_allclose(nb.epsilon[:5], [0.5 * kB, 98 * kB, 98 * kB, 98 * kB, 98 * kB])
    assert nb.exclusions.shape == (10 * NEO["n_molecules"], 2)
    assert np.all(nb.exclusions[:, 0] < nb.exclusions[:, 1])
    assert np.all(
        neo.molecule_of_atom[nb.exclusions[:, 0]] == neo.molecule_of_atom[nb.exclusions[:, 1]]
    )
    s, e = nb.mixed(np.array([0]), np.array([1]))
    assert s[0] == pytest.approx(0.5075) and e[0] == pytest.approx(kB * math.sqrt(49.0))


@pytest.mark.parametrize("which", ["melt", "neo"])
def test_nonbonded_parameters_survive_xml(which, request):
    md = request.getfixturevalue(which)
    xml = openmm.XmlSerializer.serialize(md.system)
    for back in (
        nonbonded_parameters(xml),
        nonbonded_parameters(openmm.XmlSerializer.deserialize(xml)),
    ):
        assert back.kind == md.nonbonded.kind and back.shifted == md.nonbonded.shifted
        np.testing.assert_allclose(back.sigma, md.nonbonded.sigma, rtol=1e-14)
        np.testing.assert_allclose(back.epsilon, md.nonbonded.epsilon, rtol=1e-14)
        assert back.cutoff == pytest.approx(md.nonbonded.cutoff, rel=1e-14)
        np.testing.assert_array_equal(back.exclusions, md.nonbonded.exclusions)


def test_nonbonded_parameters_rejects_what_it_cannot_represent(neo):
    system = openmm.XmlSerializer.clone(neo.system)
    nb = next(f for f in system.getForces() if isinstance(f, openmm.NonbondedForce))
    nb.setExceptionParameters(0, 0, 1, 0.0, 0.3, 0.5)  # a scaled 1-4-like pair
    with pytest.raises(ValueError, match="exception 0"):
        nonbonded_parameters(system)
    system = openmm.XmlSerializer.clone(neo.system)
    nb = next(f for f in system.getForces() if isinstance(f, openmm.NonbondedForce))
    nb.setParticleParameters(3, 0.2, 0.375, 0.8)
    with pytest.raises(ValueError, match="charge"):
        nonbonded_parameters(system)
    nb.setParticleParameters(3, 0.0, 0.375, 0.8)
    nb.setUseSwitchingFunction(True)
    with pytest.raises(ValueError, match="switching"):
        nonbonded_parameters(system)


# ---- virial pressure -----------------------------------------------------------------------


def test_virial_pressure_dilute_wca_is_ideal_gas():
    gas = build_star_melt(n_stars=400, arms=0, density=0.002, seed=3)
    ctx = reference_context(gas)
    rng = np.random.default_rng(0)
    v = rng.normal(size=(gas.n_atoms, 3))
    v *= math.sqrt(3 * gas.n_atoms * gas.kT / np.sum(v * v))  # K = 3/2 N kT exactly
    ctx.setVelocities(v)
    ideal = gas.n_atoms * gas.kT / gas.volume
    assert virial_pressure(ctx) == pytest.approx(ideal, rel=0.01)
    assert virial_pressure(ctx, kT=gas.kT) == pytest.approx(ideal, rel=0.01)


def test_virial_pressure_dense_melt_is_the_pair_virial(melt):
    x, box = melt.positions, melt.box
    p = {d: VirialPressure.for_system(melt, delta=d).configurational(x, box) for d in (1e-5, 5e-6)}
    assert p[1e-5] == pytest.approx(p[5e-6], rel=1e-7)
    # the atomic virial from the pair forces, W = Σ r_ij · f_ij (WCA pairs and FENE bonds)
    _, _, d = pairs_within(x, box, WCA_CUTOFF)
    r2 = np.einsum("ij,ij->i", d, d)
    s6 = r2**-3
    w = np.sum(24.0 * (2 * s6 * s6 - s6))
    b2 = np.einsum("ij,ij->i", bond_vectors(melt), bond_vectors(melt))
    w += np.sum(-FENE_K * b2 / (1.0 - b2 / FENE_R0**2))
    assert p[1e-5] == pytest.approx(w / (3 * melt.volume), rel=1e-7)


def test_virial_pressure_in_place_restores_the_context(melt):
    ctx = reference_context(melt)
    ctx.setVelocitiesToTemperature(melt.temperature, 1)
    before = ctx.getState(getPositions=True, getVelocities=True)
    p_private = virial_pressure(ctx)
    p_in_place = virial_pressure(ctx, in_place=True)
    after = ctx.getState(getPositions=True, getVelocities=True)
    assert p_in_place == pytest.approx(p_private, rel=1e-9)
    for get in ("getPositions", "getVelocities", "getPeriodicBoxVectors"):
        a = getattr(before, get)(asNumpy=True)._value
        b = getattr(after, get)(asNumpy=True)._value
        np.testing.assert_array_equal(a, b)


def test_molecular_virial_of_neopentane_is_the_tail_corrected_pair_virial(neo):
    """FD with molecular scaling = (1/3V) Σ f_ij·R_IJ + E_tail/V + P_imp (g(r_c) = 1)."""
    x, box, nb = neo.positions, neo.box, neo.nonbonded
    with pytest.raises(ValueError, match="constraints"):
        VirialPressure(neo.system, scaling="atomic")
    est = VirialPressure.for_system(neo)
    p_fd = est.configurational(x, box)
    i, j, d = pairs_within(x, box, nb.cutoff, nb.exclusions)
    s, e = nb.mixed(i, j)
    r2 = np.einsum("ij,ij->i", d, d)
    s6 = (s * s / r2) ** 3
    mol = neo.molecule_of_atom
    mass = np.bincount(mol, neo.masses)
    com = np.zeros((neo.n_molecules, 3))
    np.add.at(com, mol, neo.masses[:, None] * x)
    own = x - (com / mass[:, None])[mol]
    w = np.sum(24 * e * (2 * s6 * s6 - s6) / r2 * np.einsum("ij,ij->i", d, d - own[i] + own[j]))
    system = openmm.XmlSerializer.clone(neo.system)
    force = next(f for f in system.getForces() if isinstance(f, openmm.NonbondedForce))
    ctx = openmm.Context(
        system, openmm.VerletIntegrator(1e-3), openmm.Platform.getPlatformByName("Reference")
    )
    ctx.setPositions(x)
    u_tail = ctx.getState(getEnergy=True).getPotentialEnergy()
    force.setUseDispersionCorrection(False)
    ctx.reinitialize(preserveState=True)
    u_tail = (u_tail - ctx.getState(getEnergy=True).getPotentialEnergy())._value
    assert u_tail < 0
    # impulsive term: (4π r_c³/3V²) Σ_{i<j} U_ij(r_c), by hand for the two classes (its
    # factor is checked against a volume derivative of the truncated energy below)
    kB, rc, n = BOLTZMANN_KJ_PER_MOL_K, nb.cutoff, neo.n_molecules

    def u_rc(si, sj, ei, ej):
        x6 = ((si + sj) / 2 / rc) ** 6
        return 4 * math.sqrt(ei * ej) * kB * (x6 * x6 - x6)

    pairs = (
        (n * (n - 1) / 2, u_rc(0.64, 0.64, 0.5, 0.5)),
        (4 * n * (4 * n - 1) / 2 - 6 * n, u_rc(0.375, 0.375, 98, 98)),
        (4 * n * n - 4 * n, u_rc(0.64, 0.375, 0.5, 98)),
    )
    p_imp = 4 * math.pi * rc**3 / 3 / neo.volume**2 * sum(c * u for c, u in pairs)
    direct = w / (3 * neo.volume) + u_tail / neo.volume + p_imp
    # unshifted LJ: the force jump at r_c leaves an O(δ) error, ~2e-6 relative at δ = 1e-5
    assert p_fd == pytest.approx(direct, rel=1e-5)
    # the kinetic term of the molecular virial: centre-of-mass kinetic energy or n kT / V
    v = np.random.default_rng(1).normal(size=(neo.n_atoms, 3))
    p_v = np.zeros((n, 3))
    np.add.at(p_v, mol, neo.masses[:, None] * v)
    kin = np.sum(p_v**2 / mass[:, None]) / (3 * neo.volume)
    assert est(x, box, velocities=v) == pytest.approx(p_fd + kin, rel=1e-12)
    assert est(x, box, kT=neo.kT) == pytest.approx(p_fd + n * neo.kT / neo.volume, rel=1e-12)


def test_impulsive_term_is_the_mean_volume_derivative_of_the_truncated_energy(neo):
    """The unshifted LJ cut energy U_cut = U_shifted + S, S = Σ_{i<j, r_ij < r_c} U_ij(r_c) (the
    step at the cutoff, over non-excluded pairs). VirialPressure differentiates U_shifted by
    finite differences and adds −∂S/∂V as its mean, analytically. Here −∂S/∂V is measured as
    a finite difference of S itself over the affine volume scaling, averaged over uniformly
    random configurations (g = 1 at r_c, as the analytic term assumes), and must equal
    VirialPressure's term: this fails for the factor 2π/3 the code once had (half of 4π/3)."""
    nb = neo.nonbonded
    est = VirialPressure.for_system(neo)
    box = np.asarray(neo.box, dtype=float)
    volume = float(np.prod(box))
    analytic = est.impulsive_coefficient / volume**2
    rng = np.random.default_rng(7)
    delta = 0.02  # relative volume change: ~0.7 % of r_c, many pairs cross in each sample

    def step_energy(x, b):
        i, j, _ = pairs_within(x, b, nb.cutoff, nb.exclusions)
        return float(nb.pair_energy_at_cutoff(i, j).sum())

    samples = []
    for _ in range(40):
        x = rng.uniform(0.0, 1.0, (neo.n_atoms, 3)) * box
        up, down = (1.0 + delta) ** (1 / 3), (1.0 - delta) ** (1 / 3)
        s_up, s_down = step_energy(x * up, box * up), step_energy(x * down, box * down)
        samples.append(-(s_up - s_down) / (2.0 * delta * volume))
    samples = np.asarray(samples)
    mean, err = samples.mean(), samples.std(ddof=1) / math.sqrt(len(samples))
    # the finite difference of <S> ∝ 1/V is exact to O(δ²) ≈ 4e-4 relative (seen: FD
    # −3.371 ± 0.010 against −3.377 kJ/mol/nm³; the old factor gave −1.689)
    assert abs(mean - analytic) < 4 * err + 1e-3 * abs(analytic), (mean, err, analytic)
    assert abs(analytic) > 10 * err  # the test resolves the term (a factor 2 is ~20 σ away)

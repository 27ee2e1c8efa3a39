"""Mapping: schemes, centres of mass, summed forces, bead-pair forces, offline mapping, H5MD."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import h5py
import numba
import numpy as np
import openmm
import pytest
from openmm import unit

from mzdpd.io.errors import H5MDError
from mzdpd.io.h5md import H5MDWriter, open_universe, read_h5md, read_pair_forces
from mzdpd.mapping import (
    CGFrame,
    Mapper,
    MappingError,
    MappingScheme,
    MappingWarning,
    NonbondedParameters,
    arms_from_bonds,
    load_system_xml,
    map_trajectory,
    nonbonded_from_openmm,
)

# ----------------------------------------------------------------------------- helpers


def _min_image(d: np.ndarray, box: np.ndarray) -> np.ndarray:
    return d - box * np.rint(d / box)


def _numpy_com(x: np.ndarray, m: np.ndarray, groups: list[list[int]], box: np.ndarray):
    out = []
    for g in groups:
        ref = x[g[0]]
        d = _min_image(x[g] - ref, box)
        c = ref + (m[g, None] * d).sum(0) / m[g].sum()
        out.append(c % box)
    return np.array(out)


def _trimers(
    kind: str = "lj", n_side: int = 3, box: float = 2.6, seed: int = 1
) -> tuple[openmm.System, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n_side³ bent A-B-A trimers in a periodic box, equilibrated briefly (Reference platform).

    LJ: σ_A = 0.30, σ_B = 0.34 nm, ε_A = 1.0, ε_B = 0.6 kJ/mol, cutoff 0.75 nm, bonds harmonic
    (CustomBondForce), all intramolecular non-bonded pairs excluded. WCA: one σ = 0.3 nm, cut at
    2^(1/6) σ. Returns system, positions, velocities, forces (OpenMM, unwrapped) and molecule.
    """
    rng = np.random.default_rng(seed)
    n_mol = n_side**3
    system = openmm.System()
    system.setDefaultPeriodicBoxVectors(
        openmm.Vec3(box, 0, 0), openmm.Vec3(0, box, 0), openmm.Vec3(0, 0, box)
    )
    nbf = openmm.NonbondedForce()
    nbf.setNonbondedMethod(openmm.NonbondedForce.CutoffPeriodic)
    nbf.setUseDispersionCorrection(False)
    nbf.setUseSwitchingFunction(False)
    if kind == "lj":
        params = {0: (0.30, 1.0, 14.0), 1: (0.34, 0.6, 13.0)}  # sigma, epsilon, mass
        nbf.setCutoffDistance(0.75)
    else:
        params = {0: (0.30, 1.0, 14.0), 1: (0.30, 1.0, 13.0)}
        nbf.setCutoffDistance(2 ** (1 / 6) * 0.30)
    bonds = openmm.CustomBondForce("0.5*k*(r-r0)^2")
    bonds.addPerBondParameter("k")
    bonds.addPerBondParameter("r0")
    pos = []
    spacing = box / n_side
    for m in range(n_mol):
        centre = spacing * (np.array(np.unravel_index(m, (n_side,) * 3)) + 0.5)
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        b = rng.normal(size=3)
        b -= a * (a @ b)
        b /= np.linalg.norm(b)
        shape = np.array([-0.2 * a + 0.05 * b, 0.0 * a, 0.2 * a + 0.05 * b])
        first = system.getNumParticles()
        for k, t in enumerate((0, 1, 0)):
            s, e, mass = params[t]
            system.addParticle(mass)
            nbf.addParticle(0.0, s, e)
            pos.append(centre + shape[k])
        for i, j in ((0, 1), (1, 2)):
            bonds.addBond(first + i, first + j, [5000.0, 0.2])
        for i, j in ((0, 1), (1, 2), (0, 2)):
            nbf.addException(first + i, first + j, 0.0, 0.3, 0.0)
    system.addForce(nbf)
    system.addForce(bonds)
    integrator = openmm.LangevinMiddleIntegrator(300 * unit.kelvin, 5.0, 0.002)
    integrator.setRandomNumberSeed(seed)
    platform = openmm.Platform.getPlatformByName("Reference")
    context = openmm.Context(system, integrator, platform)
    context.setPositions(np.array(pos))
    context.setVelocitiesToTemperature(300 * unit.kelvin, seed)
    integrator.step(150)
    state = context.getState(getPositions=True, getVelocities=True, getForces=True)
    x = state.getPositions(asNumpy=True).value_in_unit(unit.nanometer)
    v = state.getVelocities(asNumpy=True).value_in_unit(unit.nanometer / unit.picosecond)
    f = state.getForces(asNumpy=True).value_in_unit(unit.kilojoule_per_mole / unit.nanometer)
    molecule = np.repeat(np.arange(n_mol), 3)
    return system, np.asarray(x), np.asarray(v), np.asarray(f), molecule


def _straddle(x: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Translate so that atom 1 (middle of molecule 0) sits at the box corner, wrap per atom."""
    return (x - x[1] + 0.001) % box


@pytest.fixture(scope="module")
def lj_trimers():
    return _trimers("lj")


def _brute_pair_forces(x, box, bead, nbp: NonbondedParameters, pairs):
    """F_IJ by a double loop over all atom pairs in NumPy (no cell list)."""
    n = x.shape[0]
    i, j = np.triu_indices(n, 1)
    keep = bead[i] != bead[j]
    excl = {tuple(p) for p in np.sort(nbp.exclusions, axis=1).tolist()}
    keep &= np.array([(a, b) not in excl for a, b in zip(i.tolist(), j.tolist(), strict=True)])
    i, j = i[keep], j[keep]
    d = _min_image(x[i] - x[j], box)
    r2 = (d * d).sum(1)
    sig = 0.5 * (nbp.sigma[i] + nbp.sigma[j])
    eps = np.sqrt(nbp.epsilon[i] * nbp.epsilon[j])
    on = r2 < nbp.cutoff**2
    if nbp.kind == "wca":
        on &= r2 < 2 ** (1 / 3) * sig**2
    s6 = (sig**2 / r2) ** 3
    f = np.where(on, 24 * eps * (2 * s6 * s6 - s6) / r2, 0.0)[:, None] * d
    bi, bj = bead[i], bead[j]
    swap = bi > bj
    f[swap] *= -1
    lo, hi = np.minimum(bi, bj), np.maximum(bi, bj)
    out = {}
    for a, b, ff in zip(lo.tolist(), hi.tolist(), f, strict=True):
        out[(a, b)] = out.get((a, b), 0.0) + ff
    return np.array([out.get(tuple(p), np.zeros(3)) for p in pairs.tolist()]).reshape(-1, 3)


# ----------------------------------------------------------------------------- schemes


def test_scheme_refuses_missing_and_doubled_atoms(tmp_path: Path) -> None:
    m = np.ones(8)
    with pytest.raises(MappingError) as info:
        MappingScheme.from_groups([[0, 1, 2], [2, 4], [5, 6, 6]], m)
    msg = str(info.value)
    assert "2 atoms are in no bead (atoms 3, 7)" in msg
    assert "2 in beads 0, 1" in msg and "6 in beads 2" in msg
    assert "\n" not in msg
    with pytest.raises(MappingError, match=r"outside 0\.\.7"):
        MappingScheme.from_groups([[0, 1, 2, 3], [4, 5, 6, 7, 8]], m)
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"format": "mzdpd-mapping-scheme", "beads": [[0, 1], [3]], "masses": [1] * 4})
    )
    with pytest.raises(MappingError, match=r"bad\.json: .*in no bead \(atoms 2\)"):
        MappingScheme.load(bad)


def test_scheme_builders_and_json_round_trip(tmp_path: Path) -> None:
    mol = np.array([3, 3, 3, 7, 7, 9])  # arbitrary labels, ordered
    m = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    s = MappingScheme.per_molecule(mol, m, type_names=["W", "X", "W"])
    assert s.n_beads == 3 and s.bead_of_atom.tolist() == [0, 0, 0, 1, 1, 2]
    assert s.bead_type_names == ("W", "X") and s.bead_type.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(s.bead_masses, [6.0, 9.0, 6.0])
    g = MappingScheme.from_groups(
        [[5, 0], [1, 2], [3, 4]], m, bead_types=["B", "A", "B"], molecule_of_atom=[0, 0, 0, 1, 1, 0]
    )
    assert g.bead_type_names == ("B", "A") and g.molecule_of_bead.tolist() == [0, 0, 1]
    assert g.groups() == [[0, 5], [1, 2], [3, 4]]
    path = g.save(tmp_path / "scheme.json")
    back = MappingScheme.load(path)
    for field in ("bead_of_atom", "bead_type", "atom_masses", "bead_masses", "molecule_of_bead"):
        np.testing.assert_array_equal(getattr(back, field), getattr(g, field))
    assert back.bead_type_names == g.bead_type_names
    with pytest.raises(MappingError, match="spans more than one molecule"):
        MappingScheme.from_groups([[0, 3], [1, 2, 4, 5]], m, molecule_of_atom=[0, 0, 0, 1, 1, 1])
    # a 3-arm star with arms of 2 atoms, twice: core + one bead per arm
    bonds, n_star = [], 7
    for s0 in (0, n_star):
        for arm in range(3):
            bonds += [(s0, s0 + 1 + 2 * arm), (s0 + 1 + 2 * arm, s0 + 2 + 2 * arm)]
    molecule = np.repeat([0, 1], n_star)
    arm_of = arms_from_bonds(np.array(bonds), molecule)
    assert arm_of[:n_star].tolist() == [-1, 0, 0, 1, 1, 2, 2]
    star = MappingScheme.named(
        "star_arms", molecule_of_atom=molecule, masses=np.ones(14), arm_of_atom=arm_of
    )
    assert star.n_beads == 8 and star.bead_type_names == ("core", "arm")
    assert star.bead_type.tolist() == [0, 1, 1, 1] * 2
    assert star.molecule_of_bead.tolist() == [0] * 4 + [1] * 4
    with pytest.raises(MappingError, match="no unique core"):
        arms_from_bonds(np.array([(0, 1), (1, 2)]), np.zeros(3, dtype=int))


# ----------------------------------------------------------------------------- per-bead mapping


def test_centre_of_mass_of_molecule_straddling_the_box_edge() -> None:
    box = np.array([2.0, 3.0, 4.0])
    # molecule 0 straddles x = 0 and z = 0; molecule 1 is inside the box
    x = np.array(
        [
            [1.95, 1.0, 0.05],
            [0.10, 1.1, 3.90],
            [0.05, 1.2, 3.95],
            [1.00, 1.5, 2.00],
            [1.20, 1.5, 2.00],
        ]
    )
    m = np.array([1.0, 3.0, 2.0, 1.0, 1.0])
    scheme = MappingScheme.per_molecule([0, 0, 0, 1, 1], m)
    cg = Mapper(scheme, None, cg_cutoff=0.9).map_frame(x, box)
    unwrapped_x = (1.0 * -0.05 + 3.0 * 0.10 + 2.0 * 0.05) / 6.0
    unwrapped_z = (1.0 * 4.05 + 3.0 * 3.90 + 2.0 * 3.95) / 6.0
    np.testing.assert_allclose(cg.positions[0], [unwrapped_x, 1.1 + 1 / 60, unwrapped_z % 4.0])
    np.testing.assert_allclose(cg.positions[1], [1.1, 1.5, 2.0])
    # a COM just below 0 is wrapped to just below L; unwrapped images give the same frame
    x2 = x.copy()
    x2[:3, 0] = [-0.10, 0.02, -0.02]
    cg2 = Mapper(scheme, None, 0.9).map_frame(x2 + box * [3, -2, 1], box)
    assert 0.0 <= cg2.positions[0, 0] < box[0] and cg2.positions[0, 0] > 1.9
    np.testing.assert_allclose(cg2.positions[0, 0], box[0] + (-0.1 + 0.06 - 0.04) / 6.0)
    assert cg.pair_index.shape == (0, 2) and cg.pair_force is None  # R_01 ≈ 1.06 > 0.9


def test_velocities_momentum_weighted_and_forces_summed() -> None:
    rng = np.random.default_rng(3)
    n, box = 40, np.array([3.0, 3.5, 4.0])
    perm = rng.permutation(n)
    groups = [sorted(perm[k : k + 5].tolist()) for k in range(0, n, 5)]  # scattered atoms
    m = rng.uniform(1.0, 20.0, n)
    scheme = MappingScheme.from_groups(groups, m)
    centres = rng.uniform(0, 1, (len(groups), 3)) * box
    x = np.empty((n, 3))
    for b, g in enumerate(groups):
        x[g] = (centres[b] + rng.normal(scale=0.2, size=(len(g), 3))) % box
    v = rng.normal(size=(n, 3))
    f = rng.normal(scale=100, size=(n, 3))
    cg = Mapper(scheme, None, 1.2).map_frame(x.astype(np.float32), box, v, f)
    x32 = x.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(cg.positions, _numpy_com(x32, m, groups, box), atol=1e-12)
    vcm = np.array([(m[g, None] * v[g]).sum(0) / m[g].sum() for g in groups])
    np.testing.assert_allclose(cg.velocities, vcm, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cg.forces, [f[g].sum(0) for g in groups], rtol=1e-12, atol=1e-9)
    # pairs within the cutoff, sorted, with minimum-image distances
    d = np.linalg.norm(_min_image(cg.positions[:, None] - cg.positions[None], box), axis=2)
    want = [(i, j) for i in range(8) for j in range(i + 1, 8) if d[i, j] < 1.2]
    assert cg.pair_index.tolist() == [list(p) for p in want]
    np.testing.assert_allclose(cg.pair_distance, [d[i, j] for i, j in want], rtol=1e-12)
    with pytest.raises(MappingError, match="not below half the smallest box edge"):
        Mapper(scheme, None, 1.6).map_frame(x, box)
    with pytest.raises(MappingError, match="NaN"):
        Mapper(scheme, None, 1.0).map_frame(np.full((n, 3), np.nan), box)


# ----------------------------------------------------------------------------- pair forces


@pytest.mark.parametrize("kind", ["lj", "wca"])
def test_pair_forces_sum_to_mapped_openmm_forces(kind: str, lj_trimers) -> None:
    system, x, _, f, molecule = lj_trimers if kind == "lj" else _trimers("wca", box=1.8)
    nbp = nonbonded_from_openmm(system)
    assert nbp.kind == kind and nbp.shifted == (kind == "wca")
    assert nbp.exclusions.shape == (3 * molecule.max() + 3, 2)
    vectors = system.getDefaultPeriodicBoxVectors()
    box = np.diag([[c.value_in_unit(unit.nanometer) for c in v] for v in vectors]).copy()
    xs = _straddle(x, box)
    assert np.any(np.ptp(xs[:3], axis=0) > box / 2)  # molecule 0 straddles a box edge
    masses = np.array([system.getParticleMass(i)._value for i in range(len(x))])
    scheme = MappingScheme.per_molecule(molecule, masses)
    cg_cutoff = 0.49 * box.min()  # > atomic cutoff + 2 bead radii: every interacting pair
    cg = Mapper(scheme, nbp, cg_cutoff).map_frame(xs, box, forces=f)
    assert cg.n_pairs > 0 and np.count_nonzero(np.abs(cg.pair_force).sum(1)) > 10
    groups = scheme.groups()
    np.testing.assert_allclose(cg.positions, _numpy_com(xs, masses, groups, box), atol=1e-12)
    # F_I (OpenMM, bonded terms cancel within a molecule) = Σ_J F_IJ, to double precision
    scale = np.abs(cg.forces).max()
    np.testing.assert_allclose(cg.pair_force_sum(), cg.forces, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(cg.forces.sum(0), 0.0, atol=1e-9 * scale)
    # each pair against a NumPy double loop over all atom pairs
    brute = _brute_pair_forces(xs, box, scheme.bead_of_atom, nbp, cg.pair_index)
    np.testing.assert_allclose(cg.pair_force, brute, rtol=1e-10, atol=1e-10 * scale)


def test_pair_forces_independent_of_thread_count(lj_trimers) -> None:
    system, x, v, f, molecule = lj_trimers
    nbp = nonbonded_from_openmm(system)
    masses = np.array([system.getParticleMass(i)._value for i in range(len(x))])
    box = np.full(3, 2.6)
    # a bigger, denser system: 8 periodic copies, so every thread has work
    shifts = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)]) * box
    xb = np.concatenate([x + s for s in shifts])
    reps = len(shifts)
    n = len(x)
    nb8 = NonbondedParameters(
        kind=nbp.kind,
        sigma=np.tile(nbp.sigma, reps),
        epsilon=np.tile(nbp.epsilon, reps),
        cutoff=nbp.cutoff,
        exclusions=np.concatenate([nbp.exclusions + r * n for r in range(reps)]),
        shifted=nbp.shifted,
    )
    scheme = MappingScheme.per_molecule(
        np.concatenate([molecule + r * (molecule.max() + 1) for r in range(reps)]),
        np.tile(masses, reps),
    )
    mapper = Mapper(scheme, nb8, 1.5)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = mapper.map_frame(xb, 2 * box, np.tile(v, (reps, 1)), np.tile(f, (reps, 1)))
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = mapper.map_frame(xb, 2 * box, np.tile(v, (reps, 1)), np.tile(f, (reps, 1)))
    finally:
        numba.set_num_threads(before)
    for name in ("positions", "velocities", "forces", "pair_index", "pair_force", "pair_distance"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name
    # periodic copies: the pair-force sum still equals the mapped force
    scale = np.abs(one.forces).max()
    np.testing.assert_allclose(one.pair_force_sum(), one.forces, atol=1e-9 * scale)


def test_dense_lj_with_exclusions_between_beads_against_brute_force() -> None:
    """Dense LJ, exclusions across beads, pairs beyond cg_cutoff."""
    rng = np.random.default_rng(11)
    n_side, box = 7, np.full(3, 2.0)
    grid = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = (grid + 0.5) * (box / n_side) + rng.normal(scale=0.02, size=grid.shape)
    n = len(x)  # 343 atoms: 49 rods of 7 atoms along z
    sigma = rng.uniform(0.18, 0.22, n)
    epsilon = rng.uniform(0.5, 1.5, n)
    epsilon[5] = 0.0  # an atom that does not interact
    exclusions = np.array([[0, 7], [3, 60], [100, 101], [6, 13]])  # across beads and within
    nbp = NonbondedParameters("lj", sigma, epsilon, 0.6, exclusions, False)
    scheme = MappingScheme.per_molecule(np.arange(n) // n_side, rng.uniform(1, 3, n))
    mapper = Mapper(scheme, nbp, 0.99)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = mapper.map_frame(x % box, box)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = mapper.map_frame(x % box, box)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(one.pair_force, two.pair_force)
    assert np.array_equal(one.positions, two.positions)
    image = mapper.map_frame(x + box * [1, -2, 3], box)  # other images: the same frame
    np.testing.assert_array_equal(image.pair_index, one.pair_index)
    np.testing.assert_allclose(image.pair_force, one.pair_force, rtol=1e-9, atol=1e-9)
    brute = _brute_pair_forces(x, box, scheme.bead_of_atom, nbp, one.pair_index)
    scale = np.abs(brute).max()
    np.testing.assert_allclose(one.pair_force, brute, rtol=1e-10, atol=1e-12 * scale)
    with_excl = Mapper(scheme, nbp, 0.99).map_frame(x, box).pair_force
    no_excl = NonbondedParameters("lj", sigma, epsilon, 0.6, np.zeros((0, 2), np.int64), False)
    assert not np.allclose(Mapper(scheme, no_excl, 0.99).map_frame(x, box).pair_force, with_excl)


@pytest.mark.parametrize("kind", ["lj", "wca"])
def test_pair_forces_in_a_box_of_two_cells_against_brute_force(kind: str) -> None:
    """Two or three cells along an edge: periodic images of neighbour cells coincide, the
    half stencil lists each once and the kernel falls back to minimum-image rounding."""
    rng = np.random.default_rng(5)
    box = np.array([1.3, 1.9, 1.05])  # 2, 3 and 2 cells of edge >= the 0.5 nm cutoff
    n = 120
    x = rng.uniform(0, 1, (n, 3)) * box
    x[:3] = [[0.0, 0.0, 0.0], [box[0] - 1e-12, 0.1, box[2] - 1e-17], [0.25, 0.95, 0.52]]
    sigma = rng.uniform(0.16, 0.2, n)
    epsilon = rng.uniform(0.5, 1.5, n)
    nbp = NonbondedParameters(kind, sigma, epsilon, 0.5, np.array([[0, 4], [7, 90]]), False)
    scheme = MappingScheme.per_molecule(np.arange(n) // 4, np.ones(n))
    one = Mapper(scheme, nbp, 0.51).map_frame(x, box)
    assert one.n_pairs > 0 and np.abs(one.pair_force).max() > 0
    brute = _brute_pair_forces(x, box, scheme.bead_of_atom, nbp, one.pair_index)
    scale = np.abs(brute).max()
    np.testing.assert_allclose(one.pair_force, brute, rtol=1e-10, atol=1e-12 * scale)


def test_nonbonded_from_openmm_refuses_what_it_cannot_map(tmp_path: Path) -> None:
    system = openmm.System()
    nbf = openmm.NonbondedForce()
    nbf.setNonbondedMethod(openmm.NonbondedForce.CutoffPeriodic)
    for q in (0.0, 0.5):
        system.addParticle(1.0)
        nbf.addParticle(q, 0.3, 1.0)
    system.addForce(nbf)
    with pytest.raises(MappingError, match=r"particle 1 has charge 0\.5"):
        nonbonded_from_openmm(system)
    nbf.setParticleParameters(1, 0.0, 0.3, 1.0)
    nbf.addException(0, 1, 0.0, 0.3, 0.5)
    with pytest.raises(MappingError, match="only exclusions"):
        nonbonded_from_openmm(system)
    nbf.setExceptionParameters(0, 0, 1, 0.0, 0.3, 0.0)
    nbf.setUseSwitchingFunction(True)
    with pytest.raises(MappingError, match="switching function"):
        nonbonded_from_openmm(system)
    nbf.setUseSwitchingFunction(False)
    path = tmp_path / "system.xml"
    path.write_text(openmm.XmlSerializer.serialize(system))
    nbp = nonbonded_from_openmm(load_system_xml(path))
    assert nbp.kind == "lj" and nbp.exclusions.tolist() == [[0, 1]]
    (tmp_path / "junk.xml").write_text("<System")
    with pytest.raises(MappingError, match=r"junk\.xml: not a serialised openmm\.System"):
        load_system_xml(tmp_path / "junk.xml")


# ----------------------------------------------------------------------------- offline and H5MD


def _atomistic_h5md(path: Path, xs: list, vs: list, fs: list, box, store=None) -> None:
    n = xs[0].shape[0]
    kw = {} if store is None else {"store": store}
    with H5MDWriter(path, n_particles=n, box=box, group="all", **kw) as w:
        for t, x in enumerate(xs):
            w.append(
                10 * t + 10,
                0.02 * (t + 1),
                x,
                vs[t] if "velocity" in w.store else None,
                fs[t] if "force" in w.store else None,
            )


@pytest.fixture(scope="module")
def frames(lj_trimers):
    """Three frames of the trimer melt (displaced copies of one state), wrapped per atom."""
    system, x, v, f, molecule = lj_trimers
    box = np.full(3, 2.6)
    rng = np.random.default_rng(5)
    xs = [_straddle(x + rng.normal(scale=0.002, size=x.shape), box) for _ in range(3)]
    vs = [v + t for t in range(3)]
    fs = [f * (1 + 0.1 * t) for t in range(3)]
    return system, xs, vs, fs, molecule, box


def test_offline_h5md_matches_map_frame(tmp_path: Path, frames) -> None:
    system, xs, vs, fs, molecule, box = frames
    traj = tmp_path / "aa.h5md"
    _atomistic_h5md(traj, xs, vs, fs, box)
    xml = tmp_path / "system.xml"
    xml.write_text(openmm.XmlSerializer.serialize(system))
    out = tmp_path / "cg.h5md"
    with warnings.catch_warnings():
        warnings.simplefilter("error", MappingWarning)  # full data: no warning
        result = map_trajectory(traj, None, "molecule", out, system_xml=xml, cg_cutoff=1.25)
    assert result.n_frames == 3 and result.n_beads == 27 and result.has_pair_forces
    assert result.warnings == ()
    masses = np.array([system.getParticleMass(i)._value for i in range(len(molecule))])
    scheme = MappingScheme.per_molecule(molecule, masses)
    mapper = Mapper(scheme, nonbonded_from_openmm(system), 1.25)
    cg = read_h5md(out, group="trajectory")
    pf = read_pair_forces(out)
    assert cg.species_names == ["A"] and np.allclose(cg.masses, scheme.bead_masses)
    assert pf.n_frames == 3 and pf.units["values"] == "kJ mol-1 nm-1"
    np.testing.assert_array_equal(pf.step, cg.step)
    for t in range(3):
        ref = mapper.map_frame(xs[t], box, vs[t], fs[t])  # float64 input; MDAnalysis: float32
        np.testing.assert_allclose(cg.position[t], ref.positions, atol=1e-6)
        np.testing.assert_allclose(cg.velocity[t], ref.velocities, rtol=1e-6, atol=1e-6)
        scale = np.abs(ref.forces).max()
        np.testing.assert_allclose(cg.force[t], ref.forces, atol=1e-5 * scale)
        frame = pf[t]
        np.testing.assert_array_equal(frame.pairs, ref.pair_index)
        np.testing.assert_allclose(frame.distances, ref.pair_distance, atol=1e-6)
        np.testing.assert_allclose(frame.values, ref.pair_force, atol=1e-4 * scale)
    # the CG file opens in MDAnalysis (Å units) with velocities and forces
    u = open_universe(out)
    assert u.atoms.n_atoms == 27 and len(u.trajectory) == 3
    ts = u.trajectory[2]
    np.testing.assert_allclose(ts.positions, cg.position[2] * 10, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(ts.velocities, cg.velocity[2] * 10, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(ts.forces, cg.force[2] / 10, rtol=1e-5, atol=1e-3)
    # the same with a scheme object and a stride, without a System: no pair forces
    with pytest.warns(MappingWarning, match="no pair forces"):
        r2 = map_trajectory(traj, None, scheme, tmp_path / "s.h5md", cg_cutoff=1.0, stride=2)
    assert r2.n_frames == 2 and not r2.has_pair_forces
    s = read_h5md(tmp_path / "s.h5md", group="trajectory")
    assert s.step.tolist() == [10, 30]
    np.testing.assert_allclose(s.position, cg.position[::2], atol=1e-12)
    with pytest.raises(H5MDError, match="no pair_forces"):
        read_pair_forces(tmp_path / "s.h5md")
    # non-bonded parameters given directly instead of a System XML
    nbp = nonbonded_from_openmm(system)
    r3 = map_trajectory(traj, None, scheme, tmp_path / "n.h5md", nonbonded=nbp, cg_cutoff=1.25)
    assert r3.has_pair_forces
    np.testing.assert_array_equal(read_pair_forces(tmp_path / "n.h5md").values, pf.values)


def test_offline_gromacs_trr(tmp_path: Path, frames) -> None:
    import MDAnalysis as mda
    from MDAnalysis.coordinates.memory import MemoryReader

    system, xs, vs, fs, molecule, box = frames
    n = len(molecule)
    u = mda.Universe.empty(n, trajectory=True, velocities=True, forces=True)
    u.load_new(
        np.array(xs) * 10,
        format=MemoryReader,
        velocities=np.array(vs) * 10,
        forces=np.array(fs) / 10,
        dimensions=np.r_[box * 10, 90, 90, 90],
        dt=0.5,
    )
    trr = tmp_path / "aa.trr"
    with mda.Writer(str(trr), n) as w:
        for _ in u.trajectory:
            w.write(u)
    xml = tmp_path / "system.xml"
    xml.write_text(openmm.XmlSerializer.serialize(system))
    out = tmp_path / "cg_trr.h5md"
    res = map_trajectory(trr, None, "molecule", out, system_xml=xml, cg_cutoff=1.25)
    assert res.n_frames == 3 and res.has_forces and res.has_velocities
    masses = np.array([system.getParticleMass(i)._value for i in range(n)])
    mapper = Mapper(
        MappingScheme.per_molecule(molecule, masses), nonbonded_from_openmm(system), 1.25
    )
    cg = read_h5md(out, group="trajectory")
    pf = read_pair_forces(out)
    np.testing.assert_allclose(cg.time, [0.0, 0.5, 1.0])
    for t in range(3):
        ref = mapper.map_frame(xs[t], box, vs[t], fs[t])
        scale = np.abs(ref.forces).max()
        np.testing.assert_allclose(cg.position[t], ref.positions, atol=1e-6)
        np.testing.assert_allclose(cg.force[t], ref.forces, atol=1e-5 * scale)
        np.testing.assert_array_equal(pf[t].pairs, ref.pair_index)
        np.testing.assert_allclose(pf[t].values, ref.pair_force, atol=1e-4 * scale)


def test_offline_without_forces_warns_and_stores_none(tmp_path: Path, frames) -> None:
    system, xs, vs, fs, molecule, box = frames
    traj = tmp_path / "noforce.h5md"
    _atomistic_h5md(traj, xs, vs, fs, box, store=("position", "velocity"))
    masses = np.array([system.getParticleMass(i)._value for i in range(len(molecule))])
    scheme = MappingScheme.per_molecule(molecule, masses)
    scheme_file = scheme.save(tmp_path / "scheme.json")
    xml = tmp_path / "system.xml"
    xml.write_text(openmm.XmlSerializer.serialize(system))
    out = tmp_path / "cg.h5md"
    with pytest.warns(MappingWarning, match="has no forces.*force matching") as rec:
        res = map_trajectory(traj, None, scheme_file, out, system_xml=xml, cg_cutoff=1.25)
    assert len(rec) == 1 and "\n" not in str(rec[0].message)
    assert not res.has_forces and res.has_velocities and res.has_pair_forces
    cg = read_h5md(out, group="trajectory")
    assert cg.force is None and cg.velocity is not None
    with h5py.File(out) as f:
        assert "force" not in f["particles/trajectory"]
    u = open_universe(out)
    assert u.trajectory.ts.has_velocities and not u.trajectory.ts.has_forces
    # no velocities: the same kind of warning, no velocities stored
    traj2 = tmp_path / "novel.h5md"
    _atomistic_h5md(traj2, xs, vs, fs, box, store=("position", "force"))
    with pytest.warns(MappingWarning) as rec:
        res = map_trajectory(traj2, None, scheme, tmp_path / "cg2.h5md", cg_cutoff=1.0)
    messages = [str(r.message) for r in rec]
    assert len(messages) == 2 and all("\n" not in m for m in messages)
    assert "novel.h5md: has no velocities; the CG file" in messages[0]
    assert "no System XML" in messages[1] and "Green-Kubo" in messages[1]
    assert res.has_forces and not res.has_velocities
    assert read_h5md(tmp_path / "cg2.h5md", group="trajectory").velocity is None


def test_offline_with_pdb_topology(tmp_path: Path, frames) -> None:
    from openmm import app

    system, xs, vs, fs, molecule, box = frames
    top = app.Topology()
    chain = top.addChain()
    for _ in range(molecule.max() + 1):
        res = top.addResidue("TRI", chain)
        for k in range(3):
            top.addAtom(f"C{k}", app.element.carbon, res)
    top.setPeriodicBoxVectors(np.diag(box) * unit.nanometer)
    pdb = tmp_path / "top.pdb"
    with open(pdb, "w") as fh:
        app.PDBFile.writeFile(top, xs[0] * unit.nanometer, fh)
    traj = tmp_path / "aa.h5md"
    _atomistic_h5md(traj, xs, vs, fs, box)
    xml = tmp_path / "system.xml"
    xml.write_text(openmm.XmlSerializer.serialize(system))
    out = tmp_path / "cg.h5md"
    res = map_trajectory(traj, pdb, "molecule", out, system_xml=xml, cg_cutoff=1.25, progress=True)
    cg = read_h5md(out, group="trajectory")
    assert res.n_beads == 27 and cg.species_names == ["TRI"]
    masses = np.array([system.getParticleMass(i)._value for i in range(len(molecule))])
    ref = Mapper(MappingScheme.per_molecule(molecule, masses), None, 1.25).map_frame(xs[1], box)
    np.testing.assert_allclose(cg.position[1], ref.positions, atol=1e-6)
    short = tmp_path / "short.h5md"
    _atomistic_h5md(short, [x[:-3] for x in xs], vs, fs, box, store=("position",))
    with pytest.raises(
        MappingError, match=r"short\.h5md: has 78 atoms but the topology .*top\.pdb has 81"
    ):
        map_trajectory(short, pdb, "molecule", tmp_path / "o.h5md", cg_cutoff=1.0)


def test_offline_bad_inputs_name_the_file(tmp_path: Path, frames) -> None:
    _, xs, vs, fs, molecule, box = frames
    traj = tmp_path / "aa.h5md"
    _atomistic_h5md(traj, xs[:1], vs, fs, box)
    n = len(molecule)
    with pytest.raises(MappingError, match=r"missing\.h5md: no such trajectory file"):
        map_trajectory(
            tmp_path / "missing.h5md", None, "molecule", tmp_path / "o.h5md", cg_cutoff=1
        )
    short = MappingScheme.per_molecule(molecule[:-3], np.ones(n - 3))
    with pytest.raises(MappingError, match=rf"aa\.h5md: has {n} atoms but the mapping scheme has"):
        map_trajectory(traj, None, short, tmp_path / "o.h5md", cg_cutoff=1.0)
    holey = tmp_path / "holey.json"
    groups = [list(range(k, k + 3)) for k in range(0, n - 3, 3)] + [[n - 3, n - 2]]
    holey.write_text(
        json.dumps({"format": "mzdpd-mapping-scheme", "beads": groups, "masses": [1.0] * n})
    )
    with pytest.raises(MappingError, match=rf"holey\.json: .*in no bead \(atoms {n - 1}\)"):
        map_trajectory(traj, None, holey, tmp_path / "o.h5md", cg_cutoff=1.0)
    small = openmm.System()
    for _ in range(5):
        small.addParticle(1.0)
    xml = tmp_path / "small.xml"
    xml.write_text(openmm.XmlSerializer.serialize(small))
    with pytest.raises(MappingError, match=r"small\.xml: the System has 5 particles"):
        map_trajectory(traj, None, "molecule", tmp_path / "o.h5md", system_xml=xml, cg_cutoff=1)
    with pytest.raises(MappingError, match="needs the molecules"):
        map_trajectory(traj, None, "molecule", tmp_path / "o.h5md", cg_cutoff=1.0)
    assert not (tmp_path / "o.h5md").exists()


def test_pair_force_series_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "pf.h5md"
    rng = np.random.default_rng(0)
    written = []
    with H5MDWriter(path, n_particles=6, box=[2.0, 2.0, 2.0], group="trajectory") as w:
        for t, n_pairs in enumerate([3, 0, 5]):
            pairs = np.sort(rng.choice(6, size=(n_pairs, 2), replace=True), axis=1)
            pairs = pairs[pairs[:, 0] < pairs[:, 1]]
            value = rng.normal(size=(len(pairs), 3))
            dist = rng.uniform(0.1, 1.0, len(pairs))
            w.append(
                t * 5,
                t * 0.1,
                rng.uniform(0, 2, (6, 3)),
                rng.normal(size=(6, 3)),
                rng.normal(size=(6, 3)),
            )
            w.append_pair_forces(t * 5, t * 0.1, pairs, value, dist)
            written.append((pairs, value, dist))
        with pytest.raises(ValueError, match="steps must increase"):
            w.append_pair_forces(10, 0.2, np.zeros((0, 2), int), np.zeros((0, 3)), np.zeros(0))
        with pytest.raises(H5MDError, match="NaN"):
            w.append_pair_forces(20, 0.4, [[0, 1]], [[np.nan, 0, 0]], [0.5])
        with pytest.raises(ValueError, match="I < J"):
            w.append_pair_forces(20, 0.4, [[1, 0]], [[1.0, 0, 0]], [0.5])
    pf = read_pair_forces(path)
    assert pf.n_frames == 3 and pf.step.tolist() == [0, 5, 10]
    assert pf.offset.tolist() == np.cumsum([0] + [len(p) for p, _, _ in written]).tolist()
    for t, (pairs, value, dist) in enumerate(written):
        frame = pf.frame(t)
        np.testing.assert_array_equal(frame.pairs, pairs)
        np.testing.assert_array_equal(frame.values, value)
        np.testing.assert_array_equal(frame.distances, dist)
    sel = read_pair_forces(path, frames=[2, 0])
    assert sel.step.tolist() == [10, 0]
    np.testing.assert_array_equal(sel[0].values, written[2][1])
    np.testing.assert_array_equal(sel[1].pairs, written[0][0])
    assert read_pair_forces(path, frames=slice(1, 3)).offset.tolist() == [0, 0, len(written[2][0])]
    assert len(open_universe(path).trajectory) == 3  # MDAnalysis ignores pair_forces/


def test_cgframe_is_frozen() -> None:
    scheme = MappingScheme.per_molecule([0, 0, 1, 1], np.ones(4))
    x = np.array([[0.1, 0.1, 0.1], [0.2, 0.1, 0.1], [1.0, 1.0, 1.0], [1.1, 1.0, 1.0]])
    cg = Mapper(scheme, None, 0.9).map_frame(x, np.full(3, 2.0))
    assert isinstance(cg, CGFrame) and cg.n_pairs == 0
    with pytest.raises(AttributeError):
        cg.positions = None  # type: ignore[misc]
    with pytest.raises(ValueError, match="no pair forces"):
        cg.pair_force_sum()

"""Extreme cases of the DPD engine (issue #6): stiff bonds, a steep tabulated core, overlaps,
particles on the box faces or on top of each other, one and two particles, a box just above
2 r_c, k_BT = 0 and zero friction. Each test checks physics that could fail, or that the engine
stops with a message naming the step and the fix; never NaN in what it returns."""

from __future__ import annotations

import math

import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.dpd.engine import DPDEngine, EngineError, SimulationBlowUp, State
from mzdpd.model import (
    BondType,
    CGModel,
    GrootWarrenForce,
    PairInteraction,
    TabulatedForce,
    WeightFriction,
)

A, RC = 25.0, 1.0


pytestmark = pytest.mark.usefixtures("one_numba_thread")


def brute_force_gw(positions: np.ndarray, box: np.ndarray, a: float = A) -> np.ndarray:
    """Groot–Warren conservative forces by the O(N²) minimum image (box >= 2 r_c)."""
    d = positions[:, None, :] - positions[None, :, :]
    d -= box * np.rint(d / box)
    r = np.sqrt((d * d).sum(-1))
    inside = (r < RC) & (r > 0.0)
    scale = np.where(inside, a * (1.0 - r / RC) / np.where(inside, r, 1.0), 0.0)
    return (scale[:, :, None] * d).sum(1)


def finite_thermo(thermo) -> None:
    for name in ("kinetic_energy", "potential_energy", "pressure", "momentum"):
        assert np.all(np.isfinite(getattr(thermo, name))), name


# ---- stiff bonds ---------------------------------------------------------------------------

K_STIFF, R0_BOND = 1.0e4, 0.5
PERIOD = 2.0 * math.pi * math.sqrt(0.5 / K_STIFF)  # reduced mass 1/2 amu: 0.0444 ps


def dimers(n: int, box: float, seed: int) -> State:
    rng = np.random.default_rng(seed)
    centres = rng.random((n, 3)) * box
    u = rng.standard_normal((n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    positions = np.concatenate([centres, centres + R0_BOND * u])
    velocities = rng.standard_normal((2 * n, 3))
    bonds = np.stack([np.arange(n), np.arange(n) + n], axis=1)
    return State(positions, velocities, box, np.zeros(2 * n, int), bonds, np.zeros(n, int))


def stiff_model() -> CGModel:
    return gw_model(a=0.0, gamma=45.0, bonds=(BondType("stiff", "harmonic", K_STIFF, R0_BOND),))


class BondLengths:
    interval = 5

    def __init__(self):
        self.r = []

    def sample(self, state):
        d = state.positions[state.bonds[:, 0]] - state.positions[state.bonds[:, 1]]
        self.r.append(np.linalg.norm(d, axis=1))


def test_stiff_bonds_obey_equipartition_at_a_resolving_dt():
    """k = 10⁴ kJ mol⁻¹ nm⁻² at Δt = period/40: ⟨(r − r0)²⟩ = k_BT/k (to the O((ωΔt)²) = 0.6 %
    velocity-Verlet bias) and ⟨k_BT⟩ = 1; sampling error of the variance ~2.5 %."""
    engine = DPDEngine(stiff_model(), integrator="shardlow", dt=PERIOD / 40, kT=1.0, seed=3)
    warm = engine.run(dimers(50, 4.0, 1), 500).state
    lengths = BondLengths()
    result = engine.run(warm, 3000, samplers=[lengths], thermo_interval=50)
    r = np.array(lengths.r)
    ratio = r.var() / (1.0 / K_STIFF)
    assert abs(ratio - 1.0) < 0.08, ratio
    # the r² Jacobian shifts the mean length by 2 k_BT/(k r0) = 4e-4 nm
    assert abs(r.mean() - R0_BOND - 2.0 / (K_STIFF * R0_BOND)) < 2e-4
    assert abs(result.thermo.kT_kinetic.mean() - 1.0) < 0.05
    finite_thermo(result.thermo)


@pytest.mark.parametrize("integrator", ["vv", "shardlow"])
def test_stiff_bonds_at_a_too_large_dt_stop_naming_the_step_and_the_period(integrator):
    engine = DPDEngine(stiff_model(), integrator=integrator, dt=0.02, kT=1.0, seed=3)
    start = dimers(50, 4.0, 1)
    start.step = 700
    with pytest.raises(SimulationBlowUp) as info:
        engine.run(start, 200, thermo_interval=10)
    exc = info.value
    assert 700 < exc.step <= 900
    message = str(exc)
    assert f"step {exc.step}" in message and "reduce dpd.dt (now 0.02 ps)" in message
    # ωΔt = 2.8 > 2: the advice names the bond period and a dt that resolves it
    assert "type 'stiff'" in message and "period 0.0444 ps" in message
    assert "dt <= period/20 = 0.00222 ps" in message


# ---- a steep tabulated core ------------------------------------------------------------------

SIGMA = 0.8
CORE_R = np.linspace(0.6, RC, 401)
CORE_F = np.where(
    CORE_R < 2 ** (1 / 6) * SIGMA,
    48.0 / CORE_R * (SIGMA / CORE_R) ** 12 - 24.0 / CORE_R * (SIGMA / CORE_R) ** 6,
    0.0,
)  # WCA, held at f(0.6 nm) = 2301 kJ/mol/nm below the table


def steep_model(gamma: float) -> CGModel:
    friction = WeightFriction(gamma) if gamma > 0 else None
    pair = PairInteraction("A", "A", RC, TabulatedForce(CORE_R, CORE_F), friction)
    return CGModel(("A",), (1.0,), (pair,))


def lattice(n_side: int, box: float, seed: int) -> State:
    g = (np.arange(n_side) + 0.5) * box / n_side
    positions = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    v = np.random.default_rng(seed).standard_normal(positions.shape)
    return State(positions, v - v.mean(0), box, np.zeros(len(positions), int))


class ClosestPair:
    interval = 20

    def __init__(self):
        self.r = math.inf

    def sample(self, state):
        d = state.positions[:, None] - state.positions[None]
        d -= state.box * np.rint(d / state.box)
        r = np.sqrt((d * d).sum(-1))
        self.r = min(self.r, float(r[np.triu_indices(len(r), 1)].min()))


@pytest.fixture(scope="module")
def steep_fluid():
    # friction 450: the WCA pairs sit where the weight (1 − r/r_c)² is ~0.01
    engine = DPDEngine(steep_model(450.0), integrator="shardlow", dt=0.005, kT=1.0, seed=1)
    warm = engine.run(lattice(5, 5.0, 1), 1000).state
    closest = ClosestPair()
    result = engine.run(warm, 1000, samplers=[closest], thermo_interval=20)
    return result, closest.r


def test_steep_core_runs_at_a_suitable_dt(steep_fluid):
    result, closest = steep_fluid
    finite_thermo(result.thermo)
    assert abs(result.thermo.kT_kinetic.mean() - 1.0) < 0.05
    # U(0.7 nm) = 10 k_BT: thermal pairs never get near the flat part of the table below 0.6
    assert 0.65 < closest < 0.85


def test_steep_core_conserves_energy_without_friction(steep_fluid):
    start = steep_fluid[0].state
    drift = {}
    for dt in (0.002, 0.001):
        engine = DPDEngine(steep_model(0.0), integrator="nve", dt=dt, kT=1.0, seed=1)
        e = engine.run(start, round(1.0 / dt), thermo_interval=5).thermo.total_energy
        drift[dt] = np.abs(e - e[0]).max() / start.n_particles
    assert drift[0.002] < 5e-4  # kJ/mol per particle over 1 ps (measured 1.1e-4)
    assert drift[0.002] / drift[0.001] > 2.5  # velocity Verlet: O(Δt²)


def test_steep_core_at_a_too_large_dt_stops_clearly(steep_fluid):
    start = steep_fluid[0].state
    engine = DPDEngine(steep_model(450.0), integrator="shardlow", dt=0.05, kT=1.0, seed=1)
    with pytest.raises(SimulationBlowUp) as info:
        engine.run(start, 300, thermo_interval=10)
    message = str(info.value)
    assert f"step {info.value.step}" in message and "reduce dpd.dt (now 0.05 ps)" in message
    assert "too steep core" in message
    assert "overlapping" not in message  # a thermal start: the time step is to blame


def test_overlapping_start_in_a_steep_core_stops_naming_the_overlap():
    state = State([[1, 1, 1], [1.3, 1, 1], [3, 3, 3]], np.zeros((3, 3)), 5.0, [0, 0, 0])
    engine = DPDEngine(steep_model(4.5), integrator="shardlow", dt=0.005, kT=1.0, seed=1)
    with pytest.raises(SimulationBlowUp) as info:
        engine.run(state, 50, thermo_interval=1)
    message = str(info.value)
    assert info.value.step == 1
    assert "particle 0 feels |F| = 2301 kJ/mol/nm" in message
    assert "the initial state has overlapping particles" in message
    assert "relax the start first" in message


# ---- r = 0, box faces ------------------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["vv", "shardlow", "nve"])
def test_particles_on_top_of_each_other_feel_no_force(integrator):
    """r = 0 has no direction: the pair exerts no force (also a bond at r = 0), and nothing is
    NaN; the pair separates through a third particle."""
    bonds = (BondType("b", "harmonic", 100.0, 0.3),)
    model = gw_model(gamma=0.0 if integrator == "nve" else 4.5, bonds=bonds)
    positions = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.4, 1.0, 1.0]])
    state = State(positions, np.zeros((4, 3)), 4.0, [0] * 4, bonds=[[0, 1]], bond_types=[0])
    engine = DPDEngine(model, integrator=integrator, dt=0.01, kT=1.0, seed=1)
    f = engine.forces(state)
    # particles 0, 1, 2 coincide: each feels only particle 3, pushed to −x by a (1 − 0.4)
    expected = np.zeros((4, 3))
    expected[:3, 0] = -A * 0.6
    expected[3, 0] = 3 * A * 0.6
    if integrator == "vv":  # at rest the dissipative force is zero: noise on the 3 pairs
        assert np.all(np.isfinite(f)) and np.allclose(f.sum(0), 0.0, atol=1e-12)
    else:
        np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-12)
    result = engine.run(state, 100, thermo_interval=1)
    assert np.all(np.isfinite(result.state.positions)) and np.all(
        np.isfinite(result.state.velocities)
    )
    finite_thermo(result.thermo)
    d = np.linalg.norm(result.state.positions[0] - result.state.positions[1])
    if integrator == "nve":
        assert d == 0.0  # same place, same velocity, same force from particle 3: never apart
    else:
        assert d > 0.0  # the pair noise with particle 3 differs for 0 and 1 and splits them


def test_positions_on_the_box_faces_wrap_to_the_same_forces():
    """Coordinates at 0, L, −tiny, L − ulp, L + tiny and other images: forces equal the
    brute-force minimum image. (x = −1e−17 used to be sorted into the last cell while its
    wrapped coordinate is 0, and with per-run image shifts its pairs were lost.)"""
    L = 4.0
    positions = np.array(
        [
            [0.0, 2.0, 2.0],
            [L - 0.3, 2.0, 2.0],  # 0.3 from particle 0 across the face
            [np.nextafter(L, 0.0), 3.0, 2.0],
            [-1e-17, 3.0, 2.5],  # 0.5 from particle 2 along z
            [L + 1e-15, 1.0, 1.0],
            [L, 1.0, 1.7],  # 0.7 from particle 4
            [2 * L + 0.2, -L + 3.5, 3 * L - 0.1],  # unwrapped images
            [-2 * L + 0.1, 3.2, -0.05],
        ]
    )
    state = State(positions, np.zeros_like(positions), L, np.zeros(len(positions), int))
    engine = DPDEngine(gw_model(gamma=0.0), integrator="nve", dt=0.01, kT=1.0, seed=1)
    f = engine.forces(state)
    reference = brute_force_gw(positions, state.box)
    np.testing.assert_allclose(f, reference, rtol=1e-12, atol=1e-12)
    assert abs(f[2, 2] + 12.5) < 1e-12 and abs(f[0, 0] - 17.5) < 1e-12
    # shifting everything by whole boxes changes nothing
    shifted = State(positions + L * np.array([3.0, -2.0, 5.0]), state.velocities, L, state.types)
    np.testing.assert_allclose(engine.forces(shifted), reference, rtol=1e-12, atol=1e-9)
    result = engine.run(state, 50, thermo_interval=1)
    finite_thermo(result.thermo)


# ---- one and two particles -------------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["vv", "shardlow", "nve"])
@pytest.mark.parametrize("kT", [1.0, 0.0])
def test_single_particle_moves_ballistically(integrator, kT):
    """No pairs: friction and noise do nothing, v stays, x = x0 + v t; k_BT_kin is NaN (no
    internal degree of freedom) and a fast particle is not a runaway (it used to stop the run
    as a blow-up: m v²/1 = 25 > 10 k_BT)."""
    model = gw_model(gamma=0.0 if integrator == "nve" else 4.5)
    v = np.array([[5.0, -1.0, 0.5]])
    state = State([[3.9, 0.0, 2.0]], v, 4.0, [0])
    result = DPDEngine(model, integrator=integrator, dt=0.01, kT=kT, seed=1).run(
        state, 200, thermo_interval=10
    )
    np.testing.assert_array_equal(result.state.velocities, v)
    np.testing.assert_allclose(result.state.positions, state.positions + 2.0 * v, rtol=1e-12)
    th = result.thermo
    np.testing.assert_allclose(th.kinetic_energy, 0.5 * 26.25, rtol=1e-15)
    np.testing.assert_allclose(th.momentum, np.broadcast_to(v, th.momentum.shape), rtol=1e-15)
    assert np.all(np.isnan(th.kT_kinetic))
    np.testing.assert_array_equal(th.potential_energy, 0.0)


def test_two_particles_conserve_momentum_and_act_equal_and_opposite():
    model = gw_model(gamma=4.5)
    state = State(
        [[1.0, 1.0, 1.0], [1.6, 1.2, 0.9]], [[0.3, 0.0, 0.0], [0.0, 0.2, 0.0]], 4.0, [0, 0]
    )
    for integrator in ("vv", "shardlow"):
        engine = DPDEngine(model, integrator=integrator, dt=0.01, kT=1.0, seed=2)
        f = engine.forces(state)
        np.testing.assert_array_equal(f[0], -f[1])
        result = engine.run(state, 2000, thermo_interval=10)
        p = result.thermo.momentum
        assert np.abs(p - p[0]).max() < 1e-12
        assert np.all(np.isfinite(result.thermo.kT_kinetic))
    # apart by more than r_c: no pair, both ballistic
    far = State([[0.5, 0.5, 0.5], [2.5, 2.5, 2.5]], np.zeros((2, 3)), 4.0, [0, 0])
    np.testing.assert_array_equal(DPDEngine(model, dt=0.01, kT=1.0, seed=2).forces(far), 0.0)


# ---- a box just above 2 r_c ----------------------------------------------------------------


@pytest.mark.parametrize("box", [2.0 + 1e-9, 2.5, [2.0 + 1e-9, 3.1, 5.3]])
def test_box_just_above_two_cutoffs_works(box):
    """Two cells per edge (minimum-image rounding in the kernels): forces equal the brute-force
    minimum image, momentum is conserved and reruns are bit-identical."""
    model = gw_model(gamma=4.5)
    edges = np.broadcast_to(np.asarray(box, dtype=float), (3,))
    state = State.random(model, [round(3 * np.prod(edges))], edges, 1.0, 4)
    nve = DPDEngine(gw_model(gamma=0.0), integrator="nve", dt=0.01, kT=1.0, seed=1)
    np.testing.assert_allclose(
        nve.forces(state), brute_force_gw(state.positions, state.box), rtol=1e-10, atol=1e-10
    )
    runs = []
    for _ in range(2):
        engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=6)
        runs.append(engine.run(engine.run(state, 300).state, 500, thermo_interval=10))
    np.testing.assert_array_equal(runs[0].state.positions, runs[1].state.positions)
    p = runs[0].thermo.momentum
    assert np.abs(p - p[0]).max() < 1e-10 * state.n_particles
    assert abs(runs[0].thermo.kT_kinetic.mean() - 1.0) < 0.1


@pytest.mark.parametrize("box", [2.0, 1.99, [5.0, 5.0, 1.9]])
def test_box_of_two_cutoffs_or_less_is_refused(box):
    model = gw_model()
    state = State.random(model, [20], box, 1.0, 1)
    with pytest.raises(EngineError, match=r"cutoff 1 nm must be below half the smallest box edge"):
        DPDEngine(model, dt=0.01, kT=1.0, seed=1).run(state, 1)


# ---- k_BT = 0 and zero friction --------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["vv", "shardlow"])
def test_zero_temperature_friction_only_cools_monotonically(integrator):
    """k_BT = 0, no conservative force: friction without noise removes kinetic energy at
    every step (each pair loses relative kinetic energy), conserves momentum, and the seed
    does not matter."""
    model = gw_model(a=0.0, gamma=4.5)
    state = State.random(model, [192], 4.0, 1.0, 5)
    runs = [
        DPDEngine(model, integrator=integrator, dt=0.02, kT=0.0, seed=s).run(
            state, 300, thermo_interval=1
        )
        for s in (1, 2)
    ]
    np.testing.assert_array_equal(runs[0].state.velocities, runs[1].state.velocities)
    th = runs[0].thermo
    ke = th.kinetic_energy
    assert np.all(np.diff(ke) <= 1e-12 * ke[0])
    assert ke[-1] < 0.5 * ke[0]
    assert np.abs(th.momentum - th.momentum[0]).max() < 1e-11
    finite_thermo(th)


def test_zero_temperature_with_conservative_forces_loses_energy():
    model = gw_model(gamma=4.5)
    state = State.random(model, [192], 4.0, 1.0, 5)
    th = (
        DPDEngine(model, integrator="shardlow", dt=0.01, kT=0.0, seed=1)
        .run(state, 1000, thermo_interval=10)
        .thermo
    )
    e = th.total_energy
    # dissipation only: E falls, up to the O(Δt²) wiggle of velocity Verlet
    assert np.all(np.diff(e) <= 1e-3 * abs(e[0]))
    assert e[-1] < 0.7 * e[0]


def test_hot_start_cools_without_a_false_blow_up():
    """A start 30× hotter than the bath is a quench, not a runaway (it used to stop at the
    first thermo record: k_BT = 26 > 10 k_BT)."""
    model = gw_model(gamma=4.5)
    state = State.random(model, [192], 4.0, 30.0, 1)
    th = DPDEngine(model, integrator="shardlow", dt=0.01, kT=1.0, seed=1).run(state, 500).thermo
    assert th.kT_kinetic[0] > 25.0 and th.kT_kinetic[-1] < 2.0


def test_zero_friction_is_energy_conserving_velocity_verlet():
    """γ = 0 given as a weight: the energy is conserved, max |E(t) − E(0)|/N over 4 ps.

    vv and shardlow with it run the nve code (a zero friction is compiled out), so comparing
    them with nve could not fail; tests/test_engine.py checks that a weak friction through
    their friction code is a first-order perturbation of nve."""
    state = State.random(gw_model(), [192], 4.0, 1.0, 2)
    state = (
        DPDEngine(gw_model(), integrator="shardlow", dt=0.02, kT=1.0, seed=1).run(state, 300).state
    )
    zero = CGModel(
        ("A",), (1.0,), (PairInteraction("A", "A", RC, GrootWarrenForce(A), WeightFriction(0.0)),)
    )
    run = DPDEngine(zero, integrator="vv", dt=0.01, kT=1.0, seed=9).run(
        state, 400, thermo_interval=4
    )
    e = run.thermo.total_energy
    drift = np.abs(e - e[0]).max() / state.n_particles
    assert drift < 2e-3, drift

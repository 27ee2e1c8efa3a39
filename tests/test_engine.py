"""Physics of the DPD engine on tiny systems: forces against the formulas, conservation laws,
the thermostat, determinism and blow-up detection."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.dpd.engine import DPDEngine, EngineError, SimulationBlowUp, State
from mzdpd.model import (
    BondType,
    CGModel,
    PairInteraction,
)

A, GAMMA, RC = 25.0, 4.5, 1.0


def fluid(box: float = 4.0, density: float = 3.0, seed: int = 3, kT: float = 1.0) -> State:
    n = round(density * box**3)
    return State.random(gw_model(), [n], box, kT, seed)


def two_particles(r: float, dv: np.ndarray) -> State:
    positions = np.array([[2.0, 2.0, 2.0], [2.0 + r, 2.0, 2.0]])
    velocities = np.array([0.5 * dv, -0.5 * dv])
    return State(positions, velocities, 4.0, [0, 0])


# ---- forces against the formulas -----------------------------------------------------------


def test_conservative_force_is_groot_warren():
    for r in (0.1, 0.37, 0.8, 0.999):
        engine = DPDEngine(gw_model(gamma=0.0), integrator="nve", dt=0.01, kT=0.0, seed=1)
        f = engine.forces(two_particles(r, np.zeros(3)))
        # particle 0 sits at smaller x: the repulsion pushes it towards −x
        np.testing.assert_allclose(f[0], [-A * (1 - r / RC), 0, 0], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(f[0], -f[1])
    engine = DPDEngine(gw_model(gamma=0.0), integrator="nve", dt=0.01, kT=0.0, seed=1)
    f = engine.forces(two_particles(1.2, np.zeros(3)))
    np.testing.assert_array_equal(f, 0.0)


def test_dissipative_force_parallel_and_perpendicular():
    r, gamma_perp = 0.6, 2.0
    dv = np.array([0.3, -0.7, 0.4])  # v_0 − v_1
    engine = DPDEngine(
        gw_model(a=0.0, gamma_perp=gamma_perp), integrator="vv", dt=0.01, kT=0.0, seed=1
    )
    f = engine.forces(two_particles(r, dv))
    e = np.array([-1.0, 0.0, 0.0])  # r_01 = r_0 − r_1 points along −x
    w_d = (1 - r / RC) ** 2
    expected = -GAMMA * w_d * (e @ dv) * e - gamma_perp * w_d * (dv - (e @ dv) * e)
    np.testing.assert_allclose(f[0], expected, rtol=1e-9)
    np.testing.assert_allclose(f[1], -expected, rtol=1e-9)


@pytest.mark.parametrize("gamma_perp", [0.0, 2.0])
def test_random_force_variance(gamma_perp):
    """⟨(F^R·e)²⟩ = 2 k_BT γ∥ w_D / Δt and, per transverse component, 2 k_BT γ⊥ w_D / Δt."""
    r, kT, dt = 0.5, 1.3, 0.02
    model = gw_model(a=0.0, gamma_perp=gamma_perp)
    state = two_particles(r, np.zeros(3))  # no relative velocity: the force is all noise
    engine = DPDEngine(model, integrator="vv", dt=dt, kT=kT, seed=12)
    samples = np.array([engine.forces(state, step)[0] for step in range(4000)])
    w_d = (1 - r / RC) ** 2
    var_par = 2 * kT * GAMMA * w_d / dt
    # the relative standard error of a variance from n samples of a uniform deviate is ~√(0.8/n)
    tol = 5 * math.sqrt(0.8 / len(samples))
    assert abs(samples[:, 0].var() / var_par - 1) < tol
    assert abs(samples[:, 0].mean()) < 5 * math.sqrt(var_par / len(samples))
    if gamma_perp:
        var_perp = 2 * kT * gamma_perp * w_d / dt
        for k in (1, 2):
            assert abs(samples[:, k].var() / var_perp - 1) < tol
    else:
        np.testing.assert_array_equal(samples[:, 1:], 0.0)


# ---- conservation laws and the thermostat --------------------------------------------------


@pytest.mark.parametrize("integrator", ["vv", "shardlow"])
def test_momentum_conserved_to_round_off(integrator):
    engine = DPDEngine(gw_model(gamma_perp=1.5), integrator=integrator, dt=0.04, kT=1.0, seed=5)
    result = engine.run(fluid(), 200, thermo_interval=10)
    p = result.thermo.momentum
    n = result.state.n_particles
    # round-off of N terms of size ~√(m kT) each
    assert np.abs(p).max() < 1e-10 * n
    assert np.abs(p[-1] - p[0]).max() < 1e-10 * n


def test_nve_energy_drift_shrinks_as_dt_squared():
    state = fluid(box=4.0, kT=1.0)
    model = gw_model(gamma=0.0)
    fluctuation = {}
    for dt in (0.02, 0.01):
        engine = DPDEngine(model, integrator="nve", dt=dt, kT=1.0, seed=1)
        steps = round(4.0 / dt)
        e = engine.run(state, steps, thermo_interval=max(1, steps // 100)).thermo.total_energy
        fluctuation[dt] = np.sqrt(np.mean((e - e[0]) ** 2))
    ratio = fluctuation[0.02] / fluctuation[0.01]
    assert 3.0 < ratio < 5.0, ratio


def test_shardlow_holds_temperature_at_dt_004():
    engine = DPDEngine(gw_model(), integrator="shardlow", dt=0.04, kT=1.0, seed=11)
    state = fluid(box=5.0)
    warm = engine.run(state, 300, thermo_interval=10).state
    thermo = engine.run(warm, 1500, thermo_interval=5).thermo
    assert abs(thermo.kT_kinetic.mean() - 1.0) < 0.02


def _block_mean(series: np.ndarray) -> tuple[float, float]:
    from mzdpd.analysis import block_average

    mean, error = block_average(series)
    return float(mean), float(error)


def test_shardlow_sweep_in_the_middle_holds_both_temperatures_at_dt_004():
    """With the sweep at the midpoint of the drift (B A O A B), the kinetic temperature of the
    velocities the sweep leaves (the thermo's) is k_BT within its error at Δt = 0.04, and the
    configurational one is much closer to k_BT than with the sweep at the start (1.05)."""
    engine = DPDEngine(
        gw_model(), integrator="shardlow", dt=0.04, kT=1.0, seed=12, sweep_at="middle"
    )
    warm = engine.run(fluid(box=6.0), 300, thermo_interval=10).state
    thermo = engine.run(warm, 6000, thermo_interval=5).thermo
    kT, kT_error = _block_mean(thermo.kT_kinetic[1:])
    assert 0.0 < kT_error < 0.004
    # issue 16's target, 0.5 %, beside the noise (seeds 12–14 give 0.994–0.999 ± 0.002 here)
    assert abs(kT - 1.0) < 0.005 + 2.0 * kT_error, (kT, kT_error)
    kT_conf, conf_error = _block_mean(thermo.kT_configurational[1:])
    assert abs(kT_conf - 1.0) < 0.025 + 3.0 * conf_error, (kT_conf, conf_error)


def test_sweep_at_is_validated():
    with pytest.raises(EngineError, match="sweep_at"):
        DPDEngine(gw_model(), integrator="shardlow", dt=0.04, kT=1.0, seed=1, sweep_at="end")
    with pytest.raises(EngineError, match="conservative_substeps = 1"):
        DPDEngine(
            gw_model(),
            integrator="shardlow",
            dt=0.04,
            kT=1.0,
            seed=1,
            sweep_at="middle",
            conservative_substeps=2,
        )


def _scheme(integrator: str) -> dict:
    """Engine keywords of a scheme name: an integrator, or 'shardlow-middle'."""
    if integrator == "shardlow-middle":
        return {"integrator": "shardlow", "sweep_at": "middle"}
    return {"integrator": integrator}


def test_maxwell_boltzmann_velocities_held():
    class Snapshots:
        interval = 25

        def __init__(self):
            self.velocities = []

        def sample(self, state):
            self.velocities.append(state.velocities.copy())

    engine = DPDEngine(gw_model(), integrator="shardlow", dt=0.04, kT=1.0, seed=2)
    warm = engine.run(fluid(box=5.0), 200).state
    snapshots = Snapshots()
    engine.run(warm, 1000, samplers=[snapshots])
    v = np.concatenate(snapshots.velocities).ravel()  # 40 snapshots × 1125 components
    # unit variance (k_BT/m = 1), zero mean and the zero excess kurtosis of a Gaussian
    assert abs(v.var() - 1.0) < 0.03
    assert abs(v.mean()) < 0.02
    kurtosis = np.mean(v**4) / v.var() ** 2 - 3.0
    assert abs(kurtosis) < 0.1


def test_weak_friction_is_a_first_order_perturbation_of_nve():
    """γ → 0 through the friction code of vv and shardlow (a zero friction is compiled out, so
    γ = 0 itself would run the nve code): at k_BT = 0 (no noise) the trajectory departs from
    nve's by an amount proportional to γ, for γ = 1e-9 and 1e-6 alike, and not at all in the
    γ-independent part a mistake in the friction path's conservative step would leave."""
    state = fluid(box=4.0)
    reference = DPDEngine(gw_model(gamma=0.0), integrator="nve", dt=0.02, kT=1.0, seed=1)
    ref = reference.run(state, 50).state
    for integrator in ("vv", "shardlow"):
        per_gamma = []
        for gamma in (1e-9, 1e-6):
            engine = DPDEngine(
                gw_model(gamma=gamma), integrator=integrator, dt=0.02, kT=0.0, seed=9
            )
            got = engine.run(state, 50).state
            dv = np.abs(got.velocities - ref.velocities).max()
            assert dv > 0.0  # the friction path ran
            per_gamma.append(dv / gamma)
        # linear response: the departure per unit γ is the same over three decades
        np.testing.assert_allclose(per_gamma[0], per_gamma[1], rtol=0.01)
        assert per_gamma[0] < 1e3  # O(γ t/m) with t = 1 ps, m = 1 amu, v ~ 1 nm/ps


def test_friction_without_temperature_draws_no_noise():
    """friction but k_BT = 0: no noise, the system cools and nothing random enters."""
    state = fluid(box=4.0)
    cold = DPDEngine(gw_model(), integrator="vv", dt=0.02, kT=0.0, seed=1)
    a = cold.run(state, 30).state
    b = DPDEngine(gw_model(), integrator="vv", dt=0.02, kT=0.0, seed=2).run(state, 30).state
    np.testing.assert_array_equal(a.velocities, b.velocities)


# ---- determinism ---------------------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["vv", "shardlow", "shardlow-middle"])
@pytest.mark.parametrize("box", [4.0, 5.0, 3.0, 2.5])  # 4, 5 (odd), 3 and 2 cell layers
def test_bit_identical_reruns_and_thread_counts(integrator, box):
    state = fluid(box=box)
    model = gw_model(gamma_perp=1.0)
    runs = []
    threads = numba.get_num_threads()
    try:
        for n_threads in (1, max(2, threads), 1):
            numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))
            engine = DPDEngine(model, **_scheme(integrator), dt=0.04, kT=1.0, seed=77)
            # the threaded compiled loop (a system this small would get the serial one)
            runs.append(engine.run(state, 60, parallel=True).state)
    finally:
        numba.set_num_threads(threads)
    engine = DPDEngine(model, **_scheme(integrator), dt=0.04, kT=1.0, seed=77)
    runs.append(engine.run(state, 60, parallel=False).state)
    for other in runs[1:]:
        np.testing.assert_array_equal(other.positions, runs[0].positions)
        np.testing.assert_array_equal(other.velocities, runs[0].velocities)


class _PositionProbe:
    """A sampler that keeps the step and a copy of the positions it is shown."""

    def __init__(self, interval: int) -> None:
        self.interval = interval
        self.seen: list[tuple[int, np.ndarray]] = []

    def sample(self, state: State) -> None:
        self.seen.append((state.step, state.positions.copy()))


@pytest.mark.parametrize("integrator", ["vv", "shardlow", "shardlow-middle"])
def test_steps_per_call_and_serial_loop_change_nothing(integrator):
    """However the steps are split into compiled calls, and whether the threaded or the
    serial loop runs them, the trajectory, the thermo and what samplers see are the same."""
    state = fluid(box=4.0)
    results = []
    for parallel, per_call in ((False, None), (True, None), (False, 1), (True, 13)):
        engine = DPDEngine(gw_model(gamma_perp=1.0), **_scheme(integrator), dt=0.04, kT=1.0, seed=9)
        probe = _PositionProbe(9)
        result = engine.run(
            state,
            50,
            thermo_interval=4,
            samplers=[probe],
            parallel=parallel,
            steps_per_call=per_call,
        )
        results.append((result, probe.seen))
    (first, seen), rest = results[0], results[1:]
    assert [step for step, _ in seen] == [9, 18, 27, 36, 45]
    assert first.thermo.step.tolist() == list(range(0, 51, 4))
    for other, other_seen in rest:
        np.testing.assert_array_equal(other.state.positions, first.state.positions)
        np.testing.assert_array_equal(other.state.velocities, first.state.velocities)
        np.testing.assert_array_equal(other.state.forces, first.state.forces)
        for name, values in first.thermo.as_dict().items():
            np.testing.assert_array_equal(getattr(other.thermo, name), values)
        assert [step for step, _ in other_seen] == [step for step, _ in seen]
        for (_, a), (_, b) in zip(other_seen, seen, strict=True):
            np.testing.assert_array_equal(a, b)


def test_continued_run_equals_uninterrupted():
    state = fluid(box=4.0)
    for integrator in ("vv", "shardlow"):
        engine = DPDEngine(gw_model(), integrator=integrator, dt=0.04, kT=1.0, seed=4)
        whole = engine.run(state, 40).state
        half = engine.run(engine.run(state, 20).state, 20).state
        np.testing.assert_array_equal(half.positions, whole.positions)
        np.testing.assert_array_equal(half.velocities, whole.velocities)


def test_different_seeds_differ():
    state = fluid(box=4.0)
    a = DPDEngine(gw_model(), integrator="vv", dt=0.04, kT=1.0, seed=1).run(state, 5).state
    b = DPDEngine(gw_model(), integrator="vv", dt=0.04, kT=1.0, seed=2).run(state, 5).state
    assert not np.array_equal(a.velocities, b.velocities)


# ---- bonds, observables, blow-up -----------------------------------------------------------


def test_harmonic_dimer_oscillates_with_its_frequency():
    k, r0, m = 400.0, 0.5, 1.0
    model = CGModel(
        ("A",),
        (m,),
        (PairInteraction("A", "A", RC),),
        (BondType("b", "harmonic", k=k, r0=r0),),
    )
    state = State(
        [[1.0, 1.0, 1.0], [1.0 + r0 + 0.05, 1.0, 1.0]],
        np.zeros((2, 3)),
        4.0,
        [0, 0],
        bonds=[[0, 1]],
        bond_types=[0],
    )
    omega = math.sqrt(k / (m / 2))  # reduced mass m/2
    period = 2 * math.pi / omega
    dt = period / 200
    engine = DPDEngine(model, integrator="nve", dt=dt, kT=0.0, seed=0)
    end = engine.run(state, 200).state  # one period later the dimer is back where it started
    np.testing.assert_allclose(end.positions, state.positions, atol=2e-4)


def test_table_bond_is_read_at_its_own_radius():
    """A tabulated bond holding the harmonic force gives the harmonic force at any length (the
    lookup once counted the table's padding column and read f at r n/(n − 1))."""
    k, r0 = 400.0, 0.5
    r_table = np.linspace(0.0, 1.2, 61)
    models = [
        CGModel(("A",), (1.0,), (PairInteraction("A", "A", RC),), (bond,))
        for bond in (
            BondType("b", "harmonic", k=k, r0=r0),
            BondType("b", "table", r=r_table, force_values=-k * (r_table - r0)),
        )
    ]
    for length in (0.31, 0.45, 0.5, 0.77, 1.1):
        state = State(
            [[1.0, 1.0, 1.0], [1.0 + length, 1.0, 1.0]],
            np.zeros((2, 3)),
            4.0,
            [0, 0],
            bonds=[[0, 1]],
            bond_types=[0],
        )
        harmonic, table = (
            DPDEngine(m, integrator="nve", dt=0.001, kT=0.0, seed=0).forces(state) for m in models
        )
        np.testing.assert_allclose(table, harmonic, rtol=1e-9, atol=1e-9)


def test_pressure_of_ideal_gas():
    model = CGModel(("A",), (1.0,), (PairInteraction("A", "A", RC),))
    n, box, kT = 1200, 6.0, 1.0
    state = State.random(model, [n], box, kT, 1)
    thermo = DPDEngine(model, integrator="nve", dt=0.01, kT=kT, seed=0).run(state, 0).thermo
    expected = float((state.velocities**2).sum()) / (3 * box**3)
    assert thermo.pressure[0] == pytest.approx(expected, rel=1e-12)
    assert math.isnan(thermo.kT_configurational[0])


def test_configurational_temperature_matches_kinetic():
    engine = DPDEngine(gw_model(), integrator="shardlow", dt=0.02, kT=1.0, seed=8)
    warm = engine.run(fluid(box=5.0), 400).state
    thermo = engine.run(warm, 400, thermo_interval=20).thermo
    assert abs(np.nanmean(thermo.kT_configurational) - 1.0) < 0.05


def test_blow_up_is_detected_and_named():
    engine = DPDEngine(gw_model(a=2000.0), integrator="vv", dt=0.2, kT=1.0, seed=1)
    with pytest.raises(SimulationBlowUp) as info:
        engine.run(fluid(box=4.0), 500, thermo_interval=1)
    message = str(info.value)
    assert "step" in message and "dpd.dt" in message and "shardlow" in message


def test_overlapping_particles_give_no_nan():
    positions = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.5, 1.0, 1.0]])
    state = State(positions, np.zeros((3, 3)), 4.0, [0, 0, 0])
    result = DPDEngine(gw_model(), integrator="shardlow", dt=0.01, kT=1.0, seed=1).run(state, 10)
    assert np.all(np.isfinite(result.state.positions))


def test_cutoff_above_half_box_is_refused():
    with pytest.raises(EngineError, match="half the smallest box edge"):
        DPDEngine(gw_model(), integrator="vv", dt=0.01, kT=1.0, seed=1).run(
            State.random(gw_model(), [20], 1.9, 1.0, 1), 1
        )


def test_nve_with_friction_is_refused():
    with pytest.raises(EngineError, match="nve"):
        DPDEngine(gw_model(), integrator="nve", dt=0.01, kT=1.0, seed=1)

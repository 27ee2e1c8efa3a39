"""The conservative virial pressure of the DPD engine (issue 17 item 2).

P_conservative = (Σ m v² + Σ_pairs r·F^C + Σ_bonds r·F_b) / (3V) against the same sum done by
brute force over all pairs for a known pair potential (frozen configurations, both the record
of a run's first step and one written inside the compiled step loop), and the mean of the
dissipative + random virial, P − P_conservative, that vanishes as Δt → 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from cg_models import GAMMA, RC, A, gw_model

from mzdpd.analysis.statistics import block_average
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.model import BondType, CGModel, GrootWarrenForce, PairInteraction, WeightFriction


def analytic_pressure(state: State, a: float, rc: float, mass: float, bonds=()) -> float:
    """(Σ m v² + Σ_{i<j} f(r) r + Σ_bonds r·F_b) / (3V) for f = a (1 − r/r_c), all pairs by
    brute force (minimum image); ``bonds``: (i, j, k, r0) harmonic."""
    x, box = state.positions, state.box
    d = x[:, None, :] - x[None, :, :]
    d -= box * np.rint(d / box)
    r = np.sqrt((d * d).sum(axis=-1))
    iu = np.triu_indices(len(x), 1)
    rij = r[iu]
    inside = rij < rc
    virial = float(np.sum(a * (1.0 - rij[inside] / rc) * rij[inside]))
    for i, j, k, r0 in bonds:
        # F_b on i from j is −k (r − r0) e_ij: r·F_b = −k (r − r0) r
        virial += -k * (r[i, j] - r0) * r[i, j]
    kinetic = mass * float((state.velocities**2).sum())
    return (kinetic + virial) / (3.0 * float(np.prod(box)))


def fluid(model: CGModel, box: float = 4.0, density: float = 3.0, seed: int = 3) -> State:
    return State.random(model, [round(density * box**3)], box, 1.0, seed)


@pytest.mark.parametrize("integrator", ["vv", "shardlow"])
def test_conservative_pressure_is_the_virial_of_the_pair_potential(integrator):
    """On the start record (the engine's thermo pass) and on a record written inside the step
    loop, P_conservative is the brute-force virial of a (1 − r/r_c); the total pressure with
    friction and noise differs from it."""
    model = gw_model(gamma=GAMMA)
    engine = DPDEngine(model, integrator=integrator, dt=0.02, kT=1.0, seed=4)
    state = fluid(model)
    start = engine.run(state, 0).thermo
    assert start.pressure_conservative[0] == pytest.approx(
        analytic_pressure(state, A, RC, 1.0), rel=1e-11
    )
    run = engine.run(state, 15, thermo_interval=5)
    end = run.state  # the last record is of the final state
    assert run.thermo.step[-1] == end.step
    assert run.thermo.pressure_conservative[-1] == pytest.approx(
        analytic_pressure(end, A, RC, 1.0), rel=1e-11
    )
    # the random impulses of a step move the total far from the conservative part
    assert abs(run.thermo.pressure[-1] - run.thermo.pressure_conservative[-1]) > 1e-3


def test_without_friction_total_and_conservative_pressure_agree():
    model = gw_model(gamma=0.0)
    engine = DPDEngine(model, integrator="nve", dt=0.01, kT=1.0, seed=4)
    th = engine.run(fluid(model), 20, thermo_interval=5).thermo
    np.testing.assert_allclose(th.pressure_conservative, th.pressure, rtol=1e-11)


def test_bond_virial_enters_the_conservative_pressure():
    k, r0 = 300.0, 0.45
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", RC, GrootWarrenForce(A), WeightFriction(GAMMA)),),
        (BondType("b", "harmonic", k=k, r0=r0),),
    )
    rng = np.random.default_rng(2)
    n, box = 40, 3.0
    positions = rng.uniform(0.0, box, (n, 3))
    positions[1] = positions[0] + [0.6, 0.0, 0.0]  # a stretched bond
    positions[3] = positions[2] + [0.0, 0.3, 0.0]  # a compressed one
    state = State(
        positions,
        rng.normal(0.0, 1.0, (n, 3)),
        box,
        np.zeros(n, dtype=int),
        bonds=[[0, 1], [2, 3]],
        bond_types=[0, 0],
    )
    th = DPDEngine(model, integrator="vv", dt=0.01, kT=1.0, seed=1).run(state, 0).thermo
    expected = analytic_pressure(state, A, RC, 1.0, bonds=[(0, 1, k, r0), (2, 3, k, r0)])
    assert th.pressure_conservative[0] == pytest.approx(expected, rel=1e-11)


def test_dissipative_random_pressure_vanishes_as_dt_shrinks():
    """Velocity Verlet with strong friction (γ = 20): the mean of P − P_conservative, the
    dissipative + random virial, is many standard errors above zero at Δt = 0.04 and within
    noise at Δt = 0.01 (it is a time-step error; the exact dynamics has ⟨r·F^D + r·F^R⟩ = 0)."""
    model = gw_model(gamma=20.0)
    artefact = {}
    for dt in (0.04, 0.01):
        engine = DPDEngine(model, integrator="vv", dt=dt, kT=1.0, seed=5)
        warm = engine.run(fluid(model), round(2.0 / dt)).state
        th = engine.run(warm, round(40.0 / dt), thermo_interval=5).thermo
        artefact[dt] = block_average((th.pressure - th.pressure_conservative)[1:])
    big, big_err = artefact[0.04]
    small, small_err = artefact[0.01]
    assert math.isfinite(small_err) and math.isfinite(big_err)
    assert big > 4.0 * big_err  # a real artefact at the large step
    assert abs(small) < 4.0 * small_err  # none beyond the noise at the small one
    assert big - small > 4.0 * math.hypot(big_err, small_err)  # and it shrank

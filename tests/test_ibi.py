"""IBI closed loop: a target g(r) from a known Groot–Warren fluid, recovered by IBI from BI."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.dpd.observables import RadialDistribution
from mzdpd.estimators.ibi import IterativeBoltzmannInversion, _RDFSampler
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

A, GAMMA, RC, KT = 25.0, 4.5, 1.0, 1.0
IBI_CUTOFF = 1.4  # g(r) of the GW fluid is structured beyond r_c = 1 (g(1) ~ 1.06)


@pytest.fixture(scope="module")
def target():
    model = CGModel(
        ("A",), (1.0,), (PairInteraction("A", "A", RC, GrootWarrenForce(A), WeightFriction(GAMMA)),)
    )
    state = State.random(model, [375], 5.0, KT, 1)
    engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=KT, seed=1)
    state = engine.run(state, 500).state
    rdf = RadialDistribution(1, 1.6, 32)
    engine.run(state, 10000, samplers=[_RDFSampler(rdf, 10)])
    res = rdf.result(5)
    return np.array(res.r), np.array(res.g[0, 0]), np.array(res.g_error[0, 0]), state


def make_ibi(target, **kw):
    r, g, ge, _ = target
    opts = dict(alpha=1.0, max_iterations=8, equilibration_steps=200, production_steps=3000)
    opts.update(kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the g(r_c) check is marginal (0.994 at 1.4 nm)
        return IterativeBoltzmannInversion(r, g, ge, KT, IBI_CUTOFF, seed=3, **opts)


def test_closed_loop_recovers_groot_warren(target):
    ibi = make_ibi(target)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ibi.run(target[3])
    eps = result.errors
    first, best = result.iterations[0], result.best
    # the error falls from the BI start; the noise floor noise_k ~ 0.004 (module docstring)
    assert best.error < 0.5 * first.error
    # 8 iterations from BI of a dense soft fluid do not reach the noise floor: bound at 6x it
    assert best.error < 6.0 * best.error_noise, (eps, best.error_noise)
    r, f = result.table.r, result.table.force
    sel = (r > 0.3) & (r < 0.7)
    exact = A * (1 - r[sel] / RC)
    rel = np.abs(f[sel] - exact) / exact
    rel_bi = np.abs(first.force[sel] - exact) / exact
    assert rel.mean() < 0.35, rel
    assert rel.mean() < rel_bi.mean()
    assert len(result.pair.conservative.r) == r.size


def test_resume_from_checkpoint(target, tmp_path):
    short = dict(equilibration_steps=50, production_steps=500)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = make_ibi(target, max_iterations=2, **short).run(target[3], tmp_path)
        assert [it.index for it in first.iterations] == [0, 1]
        assert sorted(p.name for p in tmp_path.iterdir()) == [
            "iteration_000.npz",
            "iteration_001.npz",
        ]
        resumed = make_ibi(target, max_iterations=3, **short).run(target[3], tmp_path)
    assert [it.index for it in resumed.iterations] == [0, 1, 2]
    for a, b in zip(first.iterations, resumed.iterations[:2], strict=True):
        assert a.error == b.error
        np.testing.assert_array_equal(a.potential, b.potential)
    with np.load(tmp_path / "iteration_001.npz") as d:
        np.testing.assert_allclose(resumed.iterations[2].potential, d["next_potential"])
    assert (tmp_path / "iteration_002.npz").exists()

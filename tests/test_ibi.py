"""IBI closed loop: a target g(r) from a known Groot–Warren fluid, recovered by IBI from BI."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mzdpd.analysis import RadialDistribution, RDFSampler
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators.ibi import IterativeBoltzmannInversion
from mzdpd.estimators.rdf import EstimatorError
from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

A, GAMMA, RC, KT = 25.0, 4.5, 1.0, 1.0
IBI_CUTOFF = 1.4  # g(r) of the GW fluid is structured beyond r_c = 1 (g(1) ~ 1.06)


pytestmark = pytest.mark.usefixtures("one_numba_thread")


@pytest.fixture(scope="module")
def target():
    model = CGModel(
        ("A",), (1.0,), (PairInteraction("A", "A", RC, GrootWarrenForce(A), WeightFriction(GAMMA)),)
    )
    state = State.random(model, [375], 5.0, KT, 1)
    engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=KT, seed=1)
    state = engine.run(state, 500).state
    rdf = RadialDistribution(1, 1.6, 32)
    engine.run(state, 10000, samplers=[RDFSampler(rdf, 10)])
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
    # 8 iterations from BI of a dense soft fluid do not reach the noise floor: bound at 6x the
    # floor of the first run's length (later runs may be longer, with a lower floor)
    assert best.error < 6.0 * first.error_noise, (eps, first.error_noise)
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
        np.testing.assert_allclose(resumed.iterations[2].potential, d["p0_next_potential"])
    assert (tmp_path / "iteration_002.npz").exists()


def test_resume_from_single_type_checkpoints_of_the_first_format(target, tmp_path):
    """Checkpoints written before multi-type IBI (unprefixed keys, no pair names) resume."""
    short = dict(equilibration_steps=50, production_steps=500)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = make_ibi(target, max_iterations=2, **short).run(target[3], tmp_path)
    for f in sorted(tmp_path.glob("iteration_*.npz")):
        with np.load(f) as d:
            old = {k[3:] if k.startswith("p0_") else k: d[k] for k in d.files}
        for k in ("format", "n_pairs", "pair_names"):
            del old[k]
        np.savez(f, **old)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        resumed = make_ibi(target, max_iterations=3, **short).run(target[3], tmp_path)
    assert [it.index for it in resumed.iterations] == [0, 1, 2]
    assert resumed.iterations[1].error == first.iterations[1].error
    with np.load(tmp_path / "iteration_001.npz") as d:
        assert "next_potential" in d.files  # iteration 1 is still the old file
        np.testing.assert_allclose(resumed.iterations[2].potential, d["next_potential"])


# ---- several bead types -----------------------------------------------------------------------

MIX = {("A", "A"): 25.0, ("B", "B"): 20.0, ("A", "B"): 25.0}  # miscible: χ ∝ Δa = 2.5 is small


def mixture_model() -> CGModel:
    pairs = tuple(
        PairInteraction(a, b, RC, GrootWarrenForce(x), WeightFriction(GAMMA))
        for (a, b), x in MIX.items()
    )
    return CGModel(("A", "B"), (1.0, 1.0), pairs)


@pytest.fixture(scope="module")
def mixture_target():
    """~2 s: 48 A + 48 B Groot–Warren beads at ρ = 1.5 in a 4 nm box (a_AA = a_AB = 25,
    a_BB = 20), 20000 steps sampling every g_ab(r) every 10 steps."""
    model = mixture_model()
    engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=KT, seed=1)
    state = engine.run(State.random(model, [48, 48], 4.0, KT, 1), 500).state
    rdf = RadialDistribution(2, 1.6, 32)
    engine.run(state, 20000, samplers=[RDFSampler(rdf, 10)])
    return rdf.result(5), state


def make_mixture_ibi(mixture_target, **kw):
    res, _ = mixture_target
    opts = dict(
        bead_type=("A", "B"),
        alpha=1.0,
        max_iterations=8,
        equilibration_steps=200,
        production_steps=4000,
        seed=3,
    )
    opts.update(kw)
    cutoff = opts.pop("cutoff", IBI_CUTOFF)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # g(r_c) checks at 1.4 nm are marginal
        return IterativeBoltzmannInversion(res.r, res.g, res.g_error, KT, cutoff, **opts)


def test_two_type_closed_loop_reaches_every_target_within_noise(mixture_target):
    """IBI from BI of the three RDFs of a known GW mixture: one engine run per iteration
    updates all three potentials, and every pair's RDF error falls into its noise (of runs of
    a fixed length here: longer runs would lower the floor it has to reach)."""
    ibi = make_mixture_ibi(mixture_target, max_production_steps=4000)
    assert [(p.type_a, p.type_b) for p in ibi.pairs] == [("A", "A"), ("A", "B"), ("B", "B")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ibi.run(mixture_target[1])
    first, best = result.iterations[0], result.best
    # at a fixed run length the rule stops as converged, or as stalled when a pair sits at the
    # floor's edge without moving by more than the noise of the difference
    assert result.status in ("converged", "stalled"), [it.pair_errors for it in result.iterations]
    for p0, pb in zip(first.pairs, best.pairs, strict=True):
        # BI of a fluid at ρ = 1.5 is 5–8 noise levels off; IBI brings each pair into its noise
        assert p0.error > 4.0 * p0.error_noise, p0.name
        assert pb.error < 0.5 * p0.error, pb.name
        assert pb.error <= 1.25 * ibi.convergence_factor * pb.error_noise, pb.name
    # the aggregate is the pair-count weighted mean of the pair errors (48 A, 48 B)
    counts = np.array([48 * 47 / 2, 48 * 48, 48 * 47 / 2])
    norms = np.array([p.norm for p in ibi.pairs])
    w = counts * norms
    assert best.error == pytest.approx(sum(w * [p.error for p in best.pairs]) / w.sum())
    # the potentials belong to their pairs: the softer B–B force (a = 20) comes out below
    # the A–A and A–B ones (a = 25) in the well-sampled range
    mean_force = {}
    for (a, b), x in MIX.items():
        table = result.table_of(a, b)
        sel = (table.r > 0.4) & (table.r < 0.8)
        mean_force[a, b] = table.force[sel].mean() / (x * (1 - table.r[sel] / RC)).mean()
        assert 0.6 < mean_force[a, b] < 1.4, mean_force
        assert result.interaction(b, a).conservative.force_values.size == table.r.size
    ratio_bb = (
        result.table_of("B", "B").force[sel].mean() / result.table_of("A", "A").force[sel].mean()
    )
    assert 0.6 < ratio_bb < 0.95, ratio_bb
    assert result.model.bead_types == ("A", "B")
    with pytest.raises(EstimatorError, match="several pairs"):
        _ = result.table


def test_cutoff_inside_the_structure_does_not_converge(mixture_target):
    """docs/design.md §5: with r_c = 0.8 nm, where every g_ab ≈ 1.2, the shift U(r_c) = 0 removes
    the structure beyond r_c and IBI stays far above the noise; at r_c = 1 nm (g ≈ 1.03) the same
    IBI reaches the noise in a few iterations."""
    inside = make_mixture_ibi(mixture_target, cutoff=0.8, max_iterations=10)
    outside = make_mixture_ibi(mixture_target, cutoff=1.0, max_iterations=10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stuck = inside.run(mixture_target[1])
        done = outside.run(mixture_target[1])
    assert done.status == "converged" and len(done.iterations) <= 6, done.errors
    # its error wanders far above the noise: it stalls, spends its budget of engine steps (the
    # default: max_iterations runs of the first length, which growing runs use up sooner), or
    # rises three times in a row and is stopped as diverged (which one depends on the noise of
    # the runs); it never runs on
    stops = ("stalled", "max_iterations", "max_steps", "diverged")
    assert not stuck.converged and stuck.status in stops, stuck.status
    spent = sum(it.production_steps + it.equilibration_steps for it in stuck.iterations)
    assert spent <= inside.max_total_steps + inside.max_production_steps + 200
    assert stuck.best.error > 3.0 * stuck.best.error_noise, stuck.errors
    assert stuck.best.error > 2.0 * done.best.error
    if stuck.status != "diverged":  # the warning gives g(r_c) of each pair
        text = " ".join(stuck.warnings)
        assert "g(r_c = 0.8 nm) = 1." in text and "inside the structure" in text, text


def test_two_type_resume_and_per_pair_cutoffs(mixture_target, tmp_path):
    """Per-pair cutoffs (either key order), and a run resumed from its checkpoints continues
    every pair from the saved next potential."""
    cutoffs = {("A", "A"): 1.4, ("B", "A"): 1.3, ("B", "B"): 1.2}
    res, state = mixture_target

    def make(n):
        return make_mixture_ibi(
            mixture_target,
            cutoff=cutoffs,
            max_iterations=n,
            equilibration_steps=50,
            production_steps=500,
            seed=5,
        )

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = make(2).run(state, tmp_path)
        resumed = make(3).run(state, tmp_path)
    assert [p.cutoff for p in make(1).pairs] == [1.4, 1.3, 1.2]
    assert [it.index for it in resumed.iterations] == [0, 1, 2]
    for a, b in zip(first.iterations, resumed.iterations[:2], strict=True):
        assert a.error == b.error
        for pa, pb in zip(a.pairs, b.pairs, strict=True):
            np.testing.assert_array_equal(pa.potential, pb.potential)
    with np.load(tmp_path / "iteration_001.npz") as d:
        for i, p in enumerate(resumed.iterations[2].pairs):
            np.testing.assert_allclose(p.potential, d[f"p{i}_next_potential"])
            assert p.r[-1] == pytest.approx([1.4, 1.3, 1.2][i])
            assert p.potential[-1] == 0.0
    # a single-type run refuses the directory of the mixture
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        single = IterativeBoltzmannInversion(res.r, res.g[0, 0], res.g_error[0, 0], KT, 1.4)
    one_type = State(state.positions, state.velocities, state.box, np.zeros_like(state.types))
    with pytest.raises(EstimatorError, match="holds pairs"):
        single.run(one_type, tmp_path)


def test_update_pressure_ramp_is_one_amplitude_with_each_pairs_cutoff(mixture_target):
    """g_k = g_target leaves only the pressure ramp: ΔU^p = A (1 − r/r_c^p), one A for all
    pairs, zero at each r_c^p, |A| capped at pressure_alpha k_BT."""
    cutoffs = {("A", "A"): 1.4, ("A", "B"): 1.3, ("B", "B"): 1.2}
    ibi = make_mixture_ibi(mixture_target, cutoff=cutoffs, pressure_target=10.0)
    res, _ = mixture_target
    u = [p.initial_potential for p in ibi.pairs]
    for pressure, expected in (
        (12.0, -0.1 * KT),
        (10.06, -0.1 * 0.04),
        (9.0, 0.1 / 1.5),
        (8.0, 0.1 * KT),
    ):
        u_next, a, n_up = ibi.update(u, res.g, res.g_error, pressure, density=1.5)
        assert a == pytest.approx(expected)
        for p, u0, u1, n in zip(ibi.pairs, u, u_next, n_up, strict=True):
            assert n > 10
            np.testing.assert_allclose(u1 - u0, a * (1 - p.grid / p.cutoff), atol=1e-12)
            assert u1[-1] == 0.0


def test_smoothing_keeps_a_linear_update_and_damps_bin_noise(mixture_target):
    """A smooth (linear) ln(g_k/g_target) passes the Savitzky–Golay smoothing unchanged, ends
    included, blended or not; white bin noise on it is damped by the local cubic's factor (0.50
    for 9 bins)."""
    res, _ = mixture_target
    rng = np.random.default_rng(0)
    plain = make_mixture_ibi(mixture_target, smooth_window=0)
    # 2h + 1 = 9 bins, the smoothed update everywhere (the default blends it with the raw one
    # by the bins' stated errors, which this injected noise ignores)
    smooth = make_mixture_ibi(mixture_target, smooth_window=9, noise_weighted_smoothing=False)
    u = [p.initial_potential for p in plain.pairs]
    trend = 0.05 * (res.r - 1.0)  # ΔU/α kT, linear in r
    g_lin = res.g * np.exp(trend)
    lin_plain, _, _ = plain.update(u, g_lin, res.g_error, 0.0, 1.5)
    lin_smooth, _, n_up = smooth.update(u, g_lin, res.g_error, 0.0, 1.5)
    lin_blend, _, _ = make_mixture_ibi(mixture_target).update(u, g_lin, res.g_error, 0.0, 1.5)
    for a, b, c in zip(lin_plain, lin_smooth, lin_blend, strict=True):
        np.testing.assert_allclose(b, a, atol=1e-12)
        np.testing.assert_allclose(c, a, atol=1e-12)
    rough_plain, rough_smooth = [], []
    for _ in range(20):
        noise = 0.05 * rng.standard_normal(res.g.shape)
        g_noisy = g_lin * np.exp(noise)
        for ibi, out in ((plain, rough_plain), (smooth, rough_smooth)):
            u_next, _, _ = ibi.update(u, g_noisy, res.g_error, 0.0, 1.5)
            for p, u1, ref in zip(ibi.pairs, u_next, lin_plain, strict=True):
                inner = (p.grid > 0.5) & (p.grid < 1.2)  # updated bins away from the ends
                dev = (u1 - ref)[inner]
                out.append(np.std(dev - dev.mean()))
    ratio = np.mean(rough_smooth) / np.mean(rough_plain)
    assert 0.38 < ratio < 0.65, ratio  # √(177/693) = 0.505 for a cubic over 9 bins
    assert min(n_up) > 10

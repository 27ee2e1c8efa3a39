"""Green–Kubo friction and the time-scale diagnostic: a closed loop through the DPD engine
(the friction the engine was given must come back), synthetic correlated forces with a known
integral, plateau failures that must be reported, pair forces that sum to the engine's forces,
and determinism."""

from __future__ import annotations

import math
from contextlib import contextmanager

import numba
import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators.friction import (
    GreenKuboFriction,
    GreenKuboWarning,
    fit_friction,
    friction_from_h5md,
    timescale_separation,
)
from mzdpd.io.h5md import H5MDWriter, PairForceSeries
from mzdpd.model import (
    TabulatedFriction,
)

RC, A, KT, DT = 1.0, 25.0, 1.0, 0.01
GAMMA_PAR, GAMMA_PERP = 4.5, 2.0


@contextmanager
def numba_threads(n: int):
    """Run with n numba threads (the CPU is shared: one thread is the fast choice here)."""
    old = numba.get_num_threads()
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        numba.set_num_threads(old)


def series(steps, pairs, forces, distances, dt=DT) -> PairForceSeries:
    offset = np.zeros(len(pairs) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in pairs], out=offset[1:])
    steps = np.asarray(steps, dtype=np.int64)
    return PairForceSeries(
        step=steps,
        time=steps * dt,
        offset=offset,
        pairs=np.concatenate(pairs),
        values=np.concatenate(forces),
        distances=np.concatenate(distances),
        units={},
    )


class PairForceRecorder:
    """Sampler: after step s, the pair forces the engine applied at s (vv, λ = ½: the force
    of step s saw the half-kicked velocities v(s) − ½Δt F(s)/m), positions, velocities, forces."""

    interval = 1

    def __init__(self, engine: DPDEngine):
        self.engine = engine
        self.steps, self.pairs, self.forces, self.distances = [], [], [], []
        self.positions, self.velocities, self.bead_forces = [], [], []
        self.worst_sum_error = 0.0

    def sample(self, state: State) -> None:
        f = self.engine.current_forces()
        half_kicked = state.velocities - 0.5 * self.engine.dt * f  # m = 1
        pairs, forces, r = self.engine.pair_forces(state, step=state.step, velocities=half_kicked)
        if len(self.steps) < 5:
            total = np.zeros_like(f)
            np.add.at(total, pairs[:, 0], forces)
            np.add.at(total, pairs[:, 1], -forces)
            self.worst_sum_error = max(self.worst_sum_error, float(np.abs(total - f).max()))
        self.steps.append(state.step)
        self.pairs.append(pairs)
        self.forces.append(forces)
        self.distances.append(r)
        self.positions.append(state.positions.copy())
        self.velocities.append(state.velocities.copy())
        self.bead_forces.append(f)


@pytest.fixture(scope="module")
def dpd_run():
    """SLOWEST PART OF THIS FILE (~5 s): 375 DPD beads (a = 25, ρ = 3, k_BT = 1, γ∥ = 4.5 and
    γ⊥ = 2.0 with the Groot–Warren weight (1 − r/r_c)², vv at Δt = 0.01 ps), 100 steps to
    equilibrate, then 300 steps recording the applied pair forces every step."""
    model = gw_model(GAMMA_PAR, GAMMA_PERP)
    engine = DPDEngine(model, integrator="vv", dt=DT, kT=KT, seed=11)
    with numba_threads(1):
        warm = engine.run(State.random(model, [375], 5.0, KT, 4), 100).state
        recorder = PairForceRecorder(engine)
        engine.run(warm, 300, samplers=[recorder])
    rec = recorder
    return {
        "series": series(rec.steps, rec.pairs, rec.forces, rec.distances),
        "positions": np.array(rec.positions),
        "velocities": np.array(rec.velocities),
        "forces": np.array(rec.bead_forces),
        "box": warm.box.copy(),
        "worst_sum_error": rec.worst_sum_error,
    }


def bin_average(result, gamma0: float) -> np.ndarray:
    """γ₀ (1 − r/r_c)² averaged over the recorded origin distances of each bin (a bin is not a
    point: across the last bin (1 − r)² changes by a factor ~1.4)."""
    edges = np.linspace(0.0, RC, result.distance_histogram.size + 1)
    centres = 0.5 * (edges[1:] + edges[:-1]).reshape(result.distance_histogram.shape)
    w = result.distance_histogram
    with np.errstate(invalid="ignore"):
        return (w * gamma0 * (1 - centres / RC) ** 2).sum(1) / w.sum(1)


# ---- engine pair forces ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("integrator", "gamma_perp", "box"),
    [("vv", GAMMA_PERP, 5.0), ("vv", 0.0, 5.0), ("vv", GAMMA_PERP, 2.5), ("shardlow", 2.0, 5.0)],
)
def test_pair_forces_sum_to_engine_forces(integrator, gamma_perp, box):
    """Σ_J F_IJ = DPDEngine.forces per particle (vector and scalar noise, image shifts and
    minimum-image rounding, shardlow's conservative-only force), pairs I < J sorted."""
    model = gw_model(GAMMA_PAR, gamma_perp)
    state = State.random(model, [round(3 * box**3)], box, KT, 8)
    engine = DPDEngine(model, integrator=integrator, dt=DT, kT=KT, seed=5)
    with numba_threads(1):
        state = engine.run(state, 10).state
        pairs, forces, r = engine.pair_forces(state, step=17)
        reference = engine.forces(state, 17)
    total = np.zeros_like(reference)
    np.add.at(total, pairs[:, 0], forces)
    np.add.at(total, pairs[:, 1], -forces)
    np.testing.assert_allclose(total, reference, rtol=0, atol=1e-10)
    assert pairs.dtype == np.int64 and np.all(pairs[:, 0] < pairs[:, 1])
    key = pairs[:, 0] * state.n_particles + pairs[:, 1]
    assert np.all(np.diff(key) > 0)  # sorted by (I, J), each pair once
    d = state.positions[pairs[:, 0]] - state.positions[pairs[:, 1]]
    d -= state.box * np.rint(d / state.box)
    np.testing.assert_allclose(r, np.linalg.norm(d, axis=1), rtol=1e-12)
    assert r.max() < RC
    # every pair within r_c is listed: count them by brute force
    n = state.n_particles
    i, j = np.triu_indices(n, 1)
    dd = state.positions[i] - state.positions[j]
    dd -= state.box * np.rint(dd / state.box)
    assert np.count_nonzero(np.einsum("ij,ij->i", dd, dd) < RC**2) == len(pairs)
    if integrator == "vv":  # the noise changes with the step, the conservative part does not
        other = engine.pair_forces(state, step=18)[1]
        assert np.abs(other - forces).max() > 1.0


def test_pair_forces_are_the_applied_forces(dpd_run):
    """Recorded from a sampler during the run: the pair forces of step s sum to the force the
    engine applied at s (the call does not disturb the run)."""
    assert dpd_run["worst_sum_error"] < 1e-10


def test_pair_forces_thread_count_independent():
    model = gw_model(GAMMA_PAR, GAMMA_PERP)
    state = State.random(model, [375], 5.0, KT, 2)
    engine = DPDEngine(model, integrator="vv", dt=DT, kT=KT, seed=3)
    out = []
    for n in (1, 2):
        with numba_threads(n):
            out.append(engine.pair_forces(state, step=4))
    for a, b in zip(*out, strict=True):
        np.testing.assert_array_equal(a, b)


# ---- the closed loop --------------------------------------------------------------------------


def test_closed_loop_recovers_engine_friction(dpd_run):
    """The engine's random force is white, so the correlation sits at lag 0: the discrete GK
    sum β Δt C_0/2 = β Δt (2 k_BT γ/Δt)/2 = γ at K = 0 (× ½ and two components for γ⊥). The
    dissipative force adds a relative +γ(r)Δt/m (≤ 4.5 % here) and makes the running integral
    decay after lag 0 (the plateau problem): the plateau must be found in the first lags where
    γ is large (not after the decay), within the first window where the integral is flat."""
    gk = GreenKuboFriction(RC, 10, KT, 20)
    with numba_threads(1):
        gk.accumulate(dpd_run["series"], dpd_run["positions"], dpd_run["box"])
        result = gk.compute(fit="weight", warn=False)
    # well sampled: r ≳ 0.3 nm, block errors ≲ 1.5 % (the soft cores keep pairs apart below)
    well = result.n_origins >= 5000
    assert well.sum() >= 6
    assert np.all(result.reached_plateau[well])
    strong = well & (result.r < 0.5)  # γ∥ ≥ 1.1 amu/ps: the decay is resolved
    assert strong.sum() >= 2
    for tau in (result.plateau_time_parallel, result.plateau_time_perpendicular):
        assert np.all(tau[strong] <= 2 * DT + 1e-12)  # before the decay, not after it
        assert np.all(tau[well] <= gk.window * DT + 1e-12)
    components = (
        (GAMMA_PAR, result.friction_parallel, result.friction_parallel_error,
         result.running_parallel, result.running_parallel_error),
        (GAMMA_PERP, result.friction_perpendicular, result.friction_perpendicular_error,
         result.running_perpendicular, result.running_perpendicular_error),
    )  # fmt: skip
    for gamma0, gamma, err, running, running_err in components:
        expected = bin_average(result, gamma0)
        # within 10 %: the rectangle rule (2γ), a missing ½ for γ⊥ or an unsubtracted mean
        # force would be off by 100 % or more
        ratio = gamma[well] / expected[well]
        assert np.all(np.abs(ratio - 1) < 0.10), ratio
        assert np.all(err[well] / expected[well] < 0.05)
        # I(0) = β Δt C_0/2 is the estimate (up to the noise of the flat bins near r_c)
        assert np.all(np.abs(running[0, well] - gamma[well]) <= 2.5 * err[well])
        # lag 0 is the maximum: later the dissipative response pulls the integral down
        assert np.all(running[:, well] < gamma[well] + 2.5 * running_err[:, well])
    # the fitted weight function is the engine's
    fit_par, fit_perp = result.fit_parallel, result.fit_perpendicular
    assert abs(fit_par.gamma0 / GAMMA_PAR - 1) < 0.10 and abs(fit_par.exponent - 2) < 0.2
    assert abs(fit_perp.gamma0 / GAMMA_PERP - 1) < 0.10 and abs(fit_perp.exponent - 2) < 0.2
    assert result.term_parallel.friction(np.array([RC]), RC)[0] == 0.0
    # the other plateau rule and projection agree where the data are good (the maximum of a
    # flat, noisy integral may fall on the last lags: such bins are reported as not reached)
    for options, n_common in (({"plateau": "maximum"}, 4), ({"projection": "instantaneous"}, 6)):
        other_gk = GreenKuboFriction(RC, 10, KT, 20, **options)
        with numba_threads(1):
            other_gk.accumulate(dpd_run["series"], dpd_run["positions"], dpd_run["box"])
            other = other_gk.compute(fit=None, warn=False)
        both = well & other.reached_plateau
        assert both.sum() >= n_common, options
        np.testing.assert_allclose(
            other.friction_parallel[both], result.friction_parallel[both], rtol=0.05
        )
        np.testing.assert_allclose(
            other.friction_perpendicular[both], result.friction_perpendicular[both], rtol=0.05
        )


@pytest.mark.filterwarnings("ignore::mzdpd.estimators.friction.GreenKuboWarning")
def test_too_short_trajectory_reports_no_plateau(dpd_run):
    s = dpd_run["series"]
    n = 12  # fewer than n_blocks × (K* + window) = 16 × 5 frames
    short = PairForceSeries(
        step=s.step[:n],
        time=s.time[:n],
        offset=s.offset[: n + 1],
        pairs=s.pairs[: s.offset[n]],
        values=s.values[: s.offset[n]],
        distances=s.distances[: s.offset[n]],
        units={},
    )
    gk = GreenKuboFriction(RC, 10, KT, 20)
    gk.accumulate(short, dpd_run["positions"][:n], dpd_run["box"])
    with pytest.warns(GreenKuboWarning, match=r"too short .* in r = "):
        result = gk.compute(fit="weight")
    assert not np.any(result.reached_plateau_parallel)
    assert not np.any(result.reached_plateau_perpendicular)
    assert np.all(np.isnan(result.friction_parallel))
    assert np.all(np.isnan(result.plateau_time_parallel))
    assert result.fit_parallel is None and result.term_parallel is None
    assert any("no friction table" in w for w in result.warnings)


def test_results_bit_identical_for_1_and_2_threads(dpd_run):
    s = dpd_run["series"]
    n = 80
    part = PairForceSeries(
        step=s.step[:n],
        time=s.time[:n],
        offset=s.offset[: n + 1],
        pairs=s.pairs[: s.offset[n]],
        values=s.values[: s.offset[n]],
        distances=s.distances[: s.offset[n]],
        units={},
    )
    results = []
    for threads in (1, 2):
        with numba_threads(threads):
            gk = GreenKuboFriction(RC, 10, KT, 10, n_blocks=4)
            gk.accumulate(part, dpd_run["positions"][:n], dpd_run["box"])
            results.append(gk.compute(fit=None, warn=False))
    a, b = results
    for name in (
        "running_parallel",
        "running_perpendicular",
        "running_parallel_error",
        "friction_parallel",
        "friction_perpendicular",
        "survival",
        "mean_force",
    ):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_h5md_two_pass_equals_in_memory(dpd_run, tmp_path):
    """friction_from_h5md reads the file in chunks (mean force, then correlations, pair
    trajectories carried across chunk boundaries) and matches the one-shot estimate; the
    time-scale diagnostic reads the same file."""
    s, n = dpd_run["series"], 60
    path = tmp_path / "cg.h5md"
    with H5MDWriter(path, n_particles=375, box=dpd_run["box"], group="trajectory") as w:
        for t in range(n):
            frame = s.frame(t)
            w.append(
                frame.step,
                frame.time,
                dpd_run["positions"][t],
                dpd_run["velocities"][t],
                dpd_run["forces"][t],
            )
            w.append_pair_forces(frame.step, frame.time, frame.pairs, frame.values, frame.distances)
    with numba_threads(1):
        from_file = friction_from_h5md(
            path, RC, KT, n_bins=10, max_lag=8, chunk_frames=17, n_blocks=4, warn=False
        )
        gk = GreenKuboFriction(RC, 10, KT, 8, n_blocks=4)
        t_end = s.offset[n]
        gk.accumulate(
            PairForceSeries(
                s.step[:n],
                s.time[:n],
                s.offset[: n + 1],
                s.pairs[:t_end],
                s.values[:t_end],
                s.distances[:t_end],
                {},
            ),
            dpd_run["positions"][:n],
            dpd_run["box"],
        )
        direct = gk.compute(warn=False)
    assert from_file.n_frames == n and from_file.sample_dt == pytest.approx(DT)
    for name in ("running_parallel", "running_perpendicular", "survival"):
        np.testing.assert_allclose(
            getattr(from_file, name), getattr(direct, name), rtol=1e-9, atol=1e-12
        )
    np.testing.assert_array_equal(from_file.n_origins, direct.n_origins)
    ts = timescale_separation(path, warn=False)
    assert ts.sample_dt == pytest.approx(DT) and ts.tau_velocity > 0


# ---- synthetic correlated forces --------------------------------------------------------------


def ar1_pairs(n_pairs, n_frames, tau, sigma=3.0, seed=1, dt=0.05):
    """Static pairs whose force is m(r) e plus an AR(1) noise of correlation time τ frames per
    component: C_k = σ² a^k, a = e^{−1/τ}, so γ∥ = β Δt σ² (1 + a)/(2 (1 − a)) exactly (the
    discrete sum), and γ⊥ (two components, × ½) the same."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.1, 0.45, n_pairs)
    e = rng.normal(size=(n_pairs, 3))
    e /= np.linalg.norm(e, axis=1)[:, None]
    base = rng.uniform(0.0, 20.0, (n_pairs, 3))
    pos = np.empty((2 * n_pairs, 3))
    pos[0::2] = base + r[:, None] * e  # R_I − R_J = r e
    pos[1::2] = base
    a = math.exp(-1.0 / tau)
    x = np.empty((n_frames, n_pairs, 3))
    x[0] = sigma * rng.normal(size=(n_pairs, 3))
    for t in range(1, n_frames):
        x[t] = a * x[t - 1] + math.sqrt(1 - a * a) * sigma * rng.normal(size=(n_pairs, 3))
    force = x + (10.0 * (1.0 - r))[None, :, None] * e[None]  # a mean force to subtract
    pairs = np.stack([np.arange(0, 2 * n_pairs, 2), np.arange(1, 2 * n_pairs, 2)], axis=1)
    steps = np.arange(n_frames) * 10
    pf = PairForceSeries(
        step=steps,
        time=np.arange(n_frames) * dt,
        offset=np.arange(n_frames + 1) * n_pairs,
        pairs=np.tile(pairs, (n_frames, 1)),
        values=force.reshape(-1, 3),
        distances=np.tile(r, n_frames),
        units={},
    )
    exact = dt * sigma**2 * (1 + a) / (2 * (1 - a))
    return pf, np.broadcast_to(pos, (n_frames, *pos.shape)), np.full(3, 40.0), exact


def test_correlated_force_plateau_after_the_rise():
    """A force correlated over 4 frames: the running integral rises to its plateau; the plateau
    rule must wait for it and the block error must cover the truth."""
    pf, pos, box, exact = ar1_pairs(150, 1000, tau=4.0)
    gk = GreenKuboFriction(RC, 2, KT, 60)
    gk.accumulate(pf, pos, box)
    result = gk.compute(fit=None, warn=False)
    assert result.reached_plateau[0] and not result.reached_plateau[1]  # bin 1 has no pairs
    for gamma, err, tau in (
        (
            result.friction_parallel[0],
            result.friction_parallel_error[0],
            result.plateau_time_parallel[0],
        ),
        (
            result.friction_perpendicular[0],
            result.friction_perpendicular_error[0],
            result.plateau_time_perpendicular[0],
        ),
    ):
        assert abs(gamma - exact) < max(4 * err, 0.0)
        assert abs(gamma / exact - 1) < 0.1
        assert 2 * 4 * 0.05 <= tau <= 60 * 0.05  # after ~2 correlation times at least
    # the mean force 10 (1 − r) was found and removed
    m = np.interp([0.2, 0.4], result.mean_force_r, result.mean_force)
    np.testing.assert_allclose(m, [8.0, 6.0], atol=0.2)
    assert any("no pair samples" in w for w in result.warnings)


@pytest.mark.filterwarnings("ignore::mzdpd.estimators.friction.GreenKuboWarning")
def test_knee_rule_takes_the_fast_part_of_a_two_time_scale_force():
    """A fast AR(1) force (correlation 1 frame) plus a weak slow one (4000 frames): the running
    integral rises to the fast part's γ, then keeps growing with the slow tail, so first_flat
    finds no plateau; the knee rule returns the fast part."""
    n_pairs, n_frames = 150, 1500
    fast, pos, box, exact_fast = ar1_pairs(n_pairs, n_frames, tau=1.0)
    rng = np.random.default_rng(7)
    a, sigma = math.exp(-1.0 / 4000.0), 0.3
    slow = np.empty((n_frames, n_pairs, 3))
    slow[0] = sigma * rng.normal(size=(n_pairs, 3))
    for t in range(1, n_frames):
        slow[t] = a * slow[t - 1] + math.sqrt(1 - a * a) * sigma * rng.normal(size=(n_pairs, 3))
    mixed = PairForceSeries(
        step=fast.step,
        time=fast.time,
        offset=fast.offset,
        pairs=fast.pairs,
        values=fast.values + slow.reshape(-1, 3),
        distances=fast.distances,
        units={},
    )
    results = {}
    for rule in ("first_flat", "knee"):
        gk = GreenKuboFriction(RC, 2, KT, 40, plateau=rule)
        gk.accumulate(mixed, pos, box)
        results[rule] = gk.compute(fit=None, warn=False)
    assert not results["first_flat"].reached_plateau_parallel[0]
    knee = results["knee"]
    assert knee.reached_plateau_parallel[0] and knee.reached_plateau_perpendicular[0]
    assert knee.plateau_time_parallel[0] <= 0.5  # soon after the fast rise (the tail: 2 ps)
    assert abs(knee.friction_parallel[0] / exact_fast - 1) < 0.15  # 1.37 at the last lag
    assert abs(knee.friction_perpendicular[0] / exact_fast - 1) < 0.15
    assert knee.running_parallel[-1, 0] > 1.2 * knee.friction_parallel[0]  # the tail is there


@pytest.mark.filterwarnings("ignore::mzdpd.estimators.friction.GreenKuboWarning")
def test_slow_force_reports_no_plateau_within_lags():
    pf, pos, box, _ = ar1_pairs(40, 400, tau=200.0)
    gk = GreenKuboFriction(RC, 2, KT, 20)
    gk.accumulate(pf, pos, box)
    with pytest.warns(GreenKuboWarning, match=r"no plateau within .* r = 0–0.5 nm \(bins 0\)"):
        result = gk.compute(fit=None)
    assert not result.reached_plateau_parallel[0] and math.isnan(result.friction_parallel[0])
    assert np.isfinite(result.running_parallel[-1, 0])  # the integral is still reported


def test_mismatched_positions_are_refused():
    pf, pos, box, _ = ar1_pairs(5, 10, tau=2.0)
    gk = GreenKuboFriction(RC, 2, KT, 4)
    with pytest.raises(ValueError, match="does not match the positions"):
        gk.accumulate(pf, pos[:, ::-1], box)


# ---- fits ---------------------------------------------------------------------------------------


def test_weight_fit_recovers_parameters_and_spline_vanishes_at_cutoff():
    r = np.linspace(0.05, 0.95, 10)
    gamma = 3.0 * (1 - r / RC) ** 1.5
    err = 0.01 * gamma + 1e-4
    fit = fit_friction(r, gamma, err, RC)
    assert fit.gamma0 == pytest.approx(3.0, rel=1e-6) and fit.exponent == pytest.approx(1.5, 1e-6)
    fixed = fit_friction(r, gamma, err, RC, exponent=1.5)
    assert fixed.gamma0 == pytest.approx(3.0, rel=1e-9) and fixed.exponent_error == 0.0
    spline = fit_friction(r, gamma, err, RC, method="spline")
    assert isinstance(spline.term, TabulatedFriction)
    grid = np.array([0.0, 0.5, 0.999999, 1.0])
    values = spline.term.friction(grid, RC)
    assert values[-1] == 0.0 and values[2] < 1e-3
    assert values[1] == pytest.approx(3.0 * 0.5**1.5, rel=0.02)


# ---- time-scale separation ----------------------------------------------------------------------


def ar1_series(n_frames, n_particles, tau, rng):
    a = math.exp(-1.0 / tau) if tau > 0 else 0.0
    x = np.empty((n_frames, n_particles, 3))
    x[0] = rng.normal(size=(n_particles, 3))
    for t in range(1, n_frames):
        x[t] = a * x[t - 1] + math.sqrt(1 - a * a) * rng.normal(size=(n_particles, 3))
    return x


@pytest.mark.filterwarnings("ignore::mzdpd.estimators.friction.GreenKuboWarning")
def test_timescale_separation_synthetic():
    rng = np.random.default_rng(5)
    dt = 0.01
    v = ar1_series(4000, 40, 20.0, rng)  # τ_v = 20 frames = 0.2 ps
    white = rng.normal(size=v.shape)
    good = timescale_separation(velocities=v, forces=white, sample_dt=dt, max_lag=200, method="1/e")
    assert good.tau_velocity == pytest.approx(0.2, rel=0.05)  # the 1/e time of e^{−t/τ}
    assert good.separated and not good.force_resolved and good.warnings == ()
    integral = timescale_separation(velocities=v, forces=white, sample_dt=dt, max_lag=200)
    assert integral.tau_velocity == pytest.approx(0.2, rel=0.15)
    assert integral.tau_force == pytest.approx(dt / 2, rel=0.1)  # white: half the first step
    slow = ar1_series(4000, 40, 10.0, rng)
    with pytest.warns(GreenKuboWarning, match="poor time-scale separation"):
        poor = timescale_separation(velocities=v, forces=slow, sample_dt=dt, max_lag=200)
    assert not poor.separated and poor.ratio > 0.3


def test_timescale_separation_of_dpd(dpd_run):
    """DPD with white noise: the force decorrelates within a few steps (the conservative part
    more slowly), the momentum over ~0.2 ps: well separated."""
    ts = timescale_separation(
        velocities=dpd_run["velocities"], forces=dpd_run["forces"], sample_dt=DT, warn=False
    )
    assert not any("poor" in w for w in ts.warnings)
    assert 0.1 < ts.tau_velocity < 0.5
    assert ts.ratio < 0.1 and ts.separated
    assert ts.force_acf[1] < 0.2  # most of the force is the white random force

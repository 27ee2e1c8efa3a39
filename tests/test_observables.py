"""Tests of mzdpd.analysis: RDF, MSD, VACF and diffusion coefficients."""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest

from mzdpd.analysis import (
    MeanSquaredDisplacement,
    RadialDistribution,
    VelocityAutocorrelation,
    diffusion_coefficient,
    diffusion_msd_time_blocks,
    diffusion_with_time_blocks,
    green_kubo_diffusion,
    msd_vacf_from_trajectory,
    multiple_tau_lags,
)

# ---------------------------------------------------------------------------------------------
# RDF
# ---------------------------------------------------------------------------------------------


def test_ideal_gas_rdf_is_one_with_consistent_errors_and_varying_box():
    rng = np.random.default_rng(1)
    n = 2000
    rdf = RadialDistribution(n_types=1, r_max=4.5, n_bins=45)
    types = np.zeros(n, dtype=np.int64)
    for frame in range(10):
        edge = 10.0 if frame % 2 == 0 else 11.0  # per-frame volume must be used
        box = np.full(3, edge)
        rdf.accumulate(rng.uniform(0.0, edge, (n, 3)), box, types)
    res = rdf.result(n_blocks=5)
    assert res.n_frames == 10 and res.n_blocks == 5
    assert res.g.shape == (1, 1, 45) and res.r.shape == (45,) and res.edges.shape == (46,)
    far = res.r > 0.5
    g = res.g[0, 0, far]
    err = res.g_error[0, 0, far]
    assert np.all(np.abs(g - 1.0) < 0.05)
    assert np.all(err > 0.0)
    # block errors agree with the scatter of g about 1: for a t-distribution with 4 degrees of
    # freedom the median |z| is 0.74
    z = np.abs(g - 1.0) / err
    assert 0.4 < np.median(z) < 1.3
    # and with Poisson counting: σ_g ≈ 1 / √(expected pairs over all frames)
    density_pairs = 0.5 * n * (n - 1) * np.mean([1 / 1000.0, 1 / 1331.0])
    expected = 10 * density_pairs * (4 * np.pi / 3) * np.diff(res.edges**3)[far]
    ratio = np.median(err * np.sqrt(expected))
    assert 0.5 < ratio < 1.5
    # running coordination: ρ 4π r³/3 for an ideal gas
    rho = (n - 1) * np.mean([1 / 1000.0, 1 / 1331.0])
    np.testing.assert_allclose(res.coordination[0, 0, -1], rho * 4 * np.pi / 3 * 4.5**3, rtol=0.02)


def test_two_type_ideal_gas_cross_rdf_is_one():
    rng = np.random.default_rng(2)
    n = 2000
    box = np.full(3, 10.0)
    types = (rng.random(n) < 0.3).astype(np.int64)  # 30% B, unequal numbers
    rdf = RadialDistribution(n_types=2, r_max=4.5, n_bins=45)
    for _ in range(10):
        rdf.accumulate(rng.uniform(0.0, 10.0, (n, 3)), box, types)
    res = rdf.result()
    far = res.r > 0.5
    np.testing.assert_array_equal(res.g[0, 1], res.g[1, 0])
    for a, b, tol in [(0, 1, 0.05), (0, 0, 0.05), (1, 1, 0.1)]:
        assert np.all(np.abs(res.g[a, b, far] - 1.0) < tol), (a, b)
    # coordination is per a-particle: N_a n_ab = N_b n_ba
    n_a, n_b = np.bincount(types)
    np.testing.assert_allclose(n_a * res.coordination[0, 1], n_b * res.coordination[1, 0])


@pytest.mark.parametrize("with_molecules", [False, True])
def test_all_pairs_histogram_equals_the_cell_list(monkeypatch, with_molecules):
    # small systems (at most 3 cells per edge) take the serial loop over all pairs: it must
    # count exactly the pairs the cell list counts, with and without molecule exclusions
    import mzdpd.kernels.rdf as kernel

    rng = np.random.default_rng(7)
    n, edge = 300, 6.0
    box = np.array([edge, 1.1 * edge, 0.9 * edge])
    positions = rng.uniform(-edge, 2 * edge, (n, 3))  # unwrapped images too
    types = rng.integers(0, 3, n)
    molecule = rng.integers(0, 40, n) if with_molecules else None
    for r_max in (2.6, 1.9):  # 2 and 3 cells along the shortest edge
        fast = kernel.pair_distance_histogram(positions, box, types, 3, r_max, 40, molecule)
        monkeypatch.setattr(kernel, "ALL_PAIRS_BELOW", 0)
        cells = kernel.pair_distance_histogram(positions, box, types, 3, r_max, 40, molecule)
        monkeypatch.undo()
        np.testing.assert_array_equal(fast, cells)
        assert fast.sum() > 0


def test_rdf_normalisation_follows_the_types_of_each_frame():
    # the per-type normalisation is kept between frames: a frame with other types must get its
    # own; the result is the average of the per-frame g
    rng = np.random.default_rng(8)
    n, box = 200, np.full(3, 8.0)
    frames = [rng.uniform(0.0, 8.0, (n, 3)) for _ in range(4)]
    types = [rng.integers(0, 2, n) for _ in range(4)]
    together = RadialDistribution(2, 3.0, 30)
    g_each = []
    for x, t in zip(frames, types, strict=True):
        together.accumulate(x, box, t)
        alone = RadialDistribution(2, 3.0, 30)
        alone.accumulate(x, box, t)
        g_each.append(alone.result(n_blocks=2).g)
    mean = together.result(n_blocks=2).g
    np.testing.assert_allclose(mean, np.mean(g_each, axis=0), rtol=1e-14, atol=1e-14)


def test_simple_cubic_lattice_shells_and_coordination():
    a, m = 1.0, 8
    grid = np.arange(m) * a
    positions = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), -1).reshape(-1, 3)
    box = np.full(3, m * a)
    rdf = RadialDistribution(n_types=1, r_max=3.5, n_bins=50)  # Δr = 0.07 nm
    rdf.accumulate(positions + 0.3, box, np.zeros(len(positions), dtype=np.int64))
    res = rdf.result()
    g = res.g[0, 0]
    assert res.n_blocks == 0 and np.all(res.g_error == 0.0)  # one frame: no error estimate
    below = res.edges[1:] <= a
    assert np.all(g[below] == 0.0)
    k_first = int(np.flatnonzero(g)[0])  # the first peak: first occupied bin, a local maximum
    assert res.edges[k_first] <= a < res.edges[k_first + 1]
    assert g[k_first] > 5.0 and g[k_first - 1] == g[k_first + 1] == 0.0
    # between the shells at a, √2 a and √3 a: 6, then 6 + 12, then 6 + 12 + 8 neighbours
    for r_between, expected in [(1.2, 6.0), (1.6, 18.0), (1.9, 26.0)]:
        k = np.searchsorted(res.edges, r_between) - 1
        assert res.coordination[0, 0, k] == pytest.approx(expected, rel=1e-12)
    # and 4πρ ∫ g r² dr over the shells gives the same number
    rho = len(positions) / np.prod(box)
    k = np.searchsorted(res.edges, 1.2) - 1
    assert rho * np.sum(g[: k + 1] * rdf.shell_volume[: k + 1]) == pytest.approx(6.0, abs=0.02)


def _dimers(rng, n_dimers, edge, bond):
    centres = rng.uniform(0.0, edge, (n_dimers, 3))
    u = rng.normal(size=(n_dimers, 3))
    u *= 0.5 * bond / np.linalg.norm(u, axis=1, keepdims=True)
    return np.concatenate([centres + u, centres - u]), np.tile(np.arange(n_dimers), 2)


def test_molecule_exclusion_removes_intramolecular_peak():
    rng = np.random.default_rng(3)
    edge, bond = 10.0, 0.3
    box = np.full(3, edge)
    molecule_ids = np.tile(np.arange(1000), 2)
    with_ids = RadialDistribution(1, 2.0, 20, molecule=molecule_ids)
    without = RadialDistribution(1, 2.0, 20)
    for _ in range(10):
        positions, _ = _dimers(rng, 1000, edge, bond)
        types = np.zeros(len(positions), dtype=np.int64)
        with_ids.accumulate(positions, box, types)
        without.accumulate(positions, box, types)
    g_in, g_out = with_ids.result(), without.result()
    k_bond = np.searchsorted(g_in.edges, bond) - 1
    assert g_out.g[0, 0, k_bond] > 3.0  # the bond shows up without exclusion
    assert abs(g_in.g[0, 0, k_bond] - 1.0) < 0.1  # and is gone with it
    assert np.all(np.abs(g_in.g[0, 0, g_in.r > 0.2] - 1.0) < 0.1)


def test_molecule_normalisation_counts_intermolecular_pairs():
    # Four big "molecules" of mixed types, all particles uniform: only a quarter of the pairs are
    # intramolecular per molecule, so a reference without the correction would give g ≈ 0.75.
    rng = np.random.default_rng(4)
    n = 2000
    box = np.full(3, 10.0)
    molecule = rng.choice(np.array([11, 3, 7, 40]), size=n)  # arbitrary, unsorted ids
    types = rng.integers(0, 2, n)
    rdf = RadialDistribution(2, 4.0, 20, molecule=molecule)
    for _ in range(8):
        rdf.accumulate(rng.uniform(0.0, 10.0, (n, 3)), box, types)
    res = rdf.result()
    far = res.r > 0.5
    for a, b in [(0, 0), (0, 1), (1, 1)]:
        assert np.all(np.abs(res.g[a, b, far] - 1.0) < 0.06), (a, b)
    # P_ab by direct enumeration of the pairs
    same_mol = molecule[:, None] == molecule[None, :]
    iu = np.triu_indices(n, 1)
    inter = ~same_mol[iu]
    ta, tb = types[iu[0]][inter], types[iu[1]][inter]
    pairs = rdf.reference_pairs(types)
    assert pairs[0, 0] == np.sum((ta == 0) & (tb == 0))
    assert pairs[1, 1] == np.sum((ta == 1) & (tb == 1))
    assert pairs[0, 1] == pairs[1, 0] == np.sum(ta != tb)


def test_rdf_result_is_frozen_and_validates():
    rdf = RadialDistribution(1, 1.0, 10)
    with pytest.raises(ValueError, match="no frames"):
        rdf.result()
    rdf.accumulate(np.random.default_rng(0).uniform(0, 3, (50, 3)), np.full(3, 3.0), [0] * 50)
    res = rdf.result()
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.g = None
    with pytest.raises(ValueError):
        res.g[0, 0, 0] = 1.0
    with pytest.raises(ValueError, match="r_max"):
        rdf.accumulate(np.zeros((50, 3)), np.full(3, 1.5), [0] * 50)


# ---------------------------------------------------------------------------------------------
# MSD and VACF
# ---------------------------------------------------------------------------------------------


def test_ballistic_msd_is_exact():
    rng = np.random.default_rng(5)
    n, dt, n_frames, n_lags = 20, 0.5, 30, 10
    x0 = rng.uniform(-5, 5, (n, 3))
    v = rng.normal(size=(n, 3))
    msd = MeanSquaredDisplacement(n, n_lags, dt)
    for k in range(n_frames):
        msd.accumulate(x0 + v * (k * dt))
    res = msd.result()
    np.testing.assert_allclose(res.lag_time, np.arange(n_lags) * dt)
    np.testing.assert_allclose(res.msd, np.mean(np.sum(v**2, 1)) * res.lag_time**2, rtol=1e-10)
    np.testing.assert_array_equal(res.n_origins, n_frames - np.arange(n_lags))


def test_short_run_reports_only_lags_with_origins():
    msd = MeanSquaredDisplacement(3, 10, 1.0)
    for k in range(4):
        msd.accumulate(np.full((3, 3), float(k)))
    res = msd.result()
    assert res.lag_time.size == 4
    np.testing.assert_allclose(res.msd, 3.0 * np.arange(4) ** 2)
    np.testing.assert_array_equal(res.n_origins, [4, 3, 2, 1])


def test_random_walk_msd_and_diffusion_coefficient():
    rng = np.random.default_rng(6)
    n, dt, s, n_lags = 500, 0.2, 0.1, 40
    types = np.arange(n) % 2
    msd = MeanSquaredDisplacement(n, n_lags, dt, types=types, linear_lags=None)
    x = np.zeros((n, 3))
    for _ in range(1500):
        msd.accumulate(x)
        x = x + rng.normal(0.0, s, (n, 3))
    res = msd.result()
    lags = np.arange(n_lags)
    np.testing.assert_allclose(res.msd[1:], 3 * s**2 * lags[1:], rtol=0.03)
    assert res.msd_by_type.shape == (2, n_lags)
    assert res.subset_msd.shape == (2, 5, n_lags)
    assert res.subset_size.sum() == n
    d_true = s**2 / (2 * dt)
    d = diffusion_coefficient(res)
    assert d.method == "einstein" and d.error_method == "particle subsets"
    assert d.fit_range == pytest.approx((8 * dt, 31 * dt))
    assert d.D == pytest.approx(d_true, rel=0.05)
    assert 0.0 < d.D_error < 0.05 * d_true
    assert abs(d.D - d_true) < 5 * d.D_error
    d1 = diffusion_coefficient(res, fit_range=(1.0, 6.0), type_index=1)
    assert d1.D == pytest.approx(d_true, rel=0.05)
    with pytest.raises(ValueError, match="at least 3"):
        diffusion_coefficient(res, fit_range=(1.0, 1.3))


def test_constant_velocity_vacf_is_flat():
    rng = np.random.default_rng(7)
    v = rng.normal(size=(15, 3))
    vacf = VelocityAutocorrelation(15, 8, 0.1)
    for _ in range(20):
        vacf.accumulate(v)
    res = vacf.result()
    np.testing.assert_allclose(res.vacf, np.mean(np.sum(v**2, 1)), rtol=1e-12)
    np.testing.assert_allclose(res.normalized, 1.0, rtol=1e-12)


def test_ornstein_uhlenbeck_vacf_and_green_kubo():
    rng = np.random.default_rng(8)
    n, dt, n_lags, n_frames = 400, 0.05, 60, 4000
    kt, mass, gamma = 2.5, 10.0, 2.0  # kJ/mol, amu, 1/ps: kT/m = 0.25 nm²/ps²
    sigma = np.sqrt(kt / mass)
    decay = np.exp(-gamma * dt)
    kick = sigma * np.sqrt(1.0 - decay**2)  # exact discretisation
    vacf = VelocityAutocorrelation(n, n_lags, dt)
    v = rng.normal(0.0, sigma, (n, 3))  # start in equilibrium
    for _ in range(n_frames):
        vacf.accumulate(v)
        v = decay * v + kick * rng.normal(size=(n, 3))
    res = vacf.result()
    assert res.vacf[0] == pytest.approx(3 * kt / mass, rel=0.01)
    np.testing.assert_allclose(res.normalized, np.exp(-gamma * res.lag_time), atol=0.015)
    gk = green_kubo_diffusion(res)
    d_true = kt / (mass * gamma)
    t_max = res.lag_time[-1]  # the longest lag on the multiple-tau grid, <= (n_lags - 1) dt
    assert (n_lags - 8) * dt <= t_max <= (n_lags - 1) * dt
    assert gk.method == "green-kubo" and gk.fit_range == pytest.approx((0.0, t_max))
    assert gk.D == pytest.approx(d_true, rel=0.05)
    assert 0.0 < gk.D_error < 0.05 * d_true
    # the truncated integral is below by the tail e^{-γ t_max} / γ, plus noise
    assert abs(gk.D - d_true * (1 - np.exp(-gamma * t_max))) < 5 * gk.D_error


def test_correlators_bit_identical_across_thread_counts():
    rng = np.random.default_rng(9)
    frames = rng.normal(size=(50, 301, 3))
    types = rng.integers(0, 3, 301)
    before = numba.get_num_threads()
    results = []
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            msd = MeanSquaredDisplacement(301, 17, 0.1, types=types)
            vacf = VelocityAutocorrelation(301, 17, 0.1, types=types)
            for x, v in zip(np.cumsum(frames, axis=0), frames, strict=True):
                msd.accumulate(x)
                vacf.accumulate(v)
            results.append((msd.result(), vacf.result()))
    finally:
        numba.set_num_threads(before)
    (m1, v1), (m2, v2) = results
    for name in ("msd", "msd_by_type", "subset_msd"):
        np.testing.assert_array_equal(getattr(m1, name), getattr(m2, name))
    for name in ("vacf", "normalized", "vacf_by_type", "subset_vacf"):
        np.testing.assert_array_equal(getattr(v1, name), getattr(v2, name))


def test_memory_bounded_beyond_n_lags():
    n, n_lags = 30, 7
    msd = MeanSquaredDisplacement(n, n_lags, 1.0)
    nbytes = msd.state_nbytes
    rng = np.random.default_rng(10)
    x = np.zeros((n, 3))
    for _ in range(10 * n_lags):
        x = x + rng.normal(size=(n, 3))
        msd.accumulate(x)
    assert msd.state_nbytes == nbytes
    # the multiple-tau state grows with the logarithm of the longest lag, the linear one with it
    linear = MeanSquaredDisplacement(n, 4096, 1.0, linear_lags=None).state_nbytes
    logarithmic = MeanSquaredDisplacement(n, 4096, 1.0, linear_lags=32).state_nbytes
    assert logarithmic < linear / 10
    res = msd.result()
    assert res.msd.shape == (n_lags,)
    np.testing.assert_array_equal(res.n_origins, 10 * n_lags - np.arange(n_lags))


def test_ring_buffer_matches_direct_multiple_origin_average():
    rng = np.random.default_rng(11)
    n, n_lags, n_frames = 12, 5, 23
    traj = np.cumsum(rng.normal(size=(n_frames, n, 3)), axis=0)
    msd = MeanSquaredDisplacement(n, n_lags, 0.5)
    vacf = VelocityAutocorrelation(n, n_lags, 0.5)
    for f in traj:
        msd.accumulate(f)
        vacf.accumulate(f)
    direct_msd = [np.mean(np.sum((traj[k:] - traj[: n_frames - k]) ** 2, -1)) for k in range(5)]
    direct_vacf = [np.mean(np.sum(traj[k:] * traj[: n_frames - k], -1)) for k in range(5)]
    np.testing.assert_allclose(msd.result().msd, direct_msd, rtol=1e-12)
    np.testing.assert_allclose(vacf.result().vacf, direct_vacf, rtol=1e-12)


def test_correlator_validation():
    msd = MeanSquaredDisplacement(4, 3, 0.1)
    with pytest.raises(ValueError, match="no frames"):
        msd.result()
    with pytest.raises(ValueError, match="shape"):
        msd.accumulate(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        msd.accumulate(np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="sample_dt"):
        VelocityAutocorrelation(4, 3, 0.0)


def _random_walk(n: int, n_frames: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0.0, 0.1, (n_frames, n, 3)), axis=0)


def test_multiple_tau_lag_grid():
    lags, block = multiple_tau_lags(400, linear_lags=32, block_length=16)
    np.testing.assert_array_equal(lags[:32], np.arange(32))
    np.testing.assert_array_equal(block[:32], 1)
    assert np.all(np.diff(lags) > 0) and lags[-1] <= 399 and lags[-1] > 399 / 1.2
    # beyond the linear lags: k 2^l with 8 <= k < 16, so the window 2^l is at most 1/8 of the lag
    coarse = block > 1
    assert np.all(lags[coarse] % block[coarse] == 0)
    k = lags[coarse] // block[coarse]
    assert k.min() >= 8 and k.max() <= 15
    # all lags exactly when the linear part covers them
    lags, block = multiple_tau_lags(20, linear_lags=32)
    np.testing.assert_array_equal(lags, np.arange(20))
    with pytest.raises(ValueError, match="linear_lags"):
        multiple_tau_lags(400, linear_lags=8)


def test_multiple_tau_linear_lags_equal_the_exact_estimator():
    n, n_frames, n_lags, dt = 20, 1500, 400, 0.1
    x = _random_walk(n, n_frames, 12)
    v = np.diff(x, axis=0, prepend=x[:1])
    msd = MeanSquaredDisplacement(n, n_lags, dt, linear_lags=32)
    vacf = VelocityAutocorrelation(n, n_lags, dt, linear_lags=32)
    for xf, vf in zip(x, v, strict=True):
        msd.accumulate(xf)
        vacf.accumulate(vf)
    exact_msd, exact_vacf = msd_vacf_from_trajectory(x, v, dt, n_lags - 1)
    m, c = msd.result(), vacf.result()
    linear = m.block_samples == 1
    assert linear.sum() == 32
    np.testing.assert_allclose(m.msd[linear], exact_msd.msd[:32], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(c.vacf[linear], exact_vacf.vacf[:32], rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(m.n_origins[linear], n_frames - np.arange(32))
    # the coarse lags: a linear MSD is exact on the block means with their within-block spread,
    # so they agree with the exact estimator on the same frames to within its (shared) noise
    lag = np.rint(m.lag_time / dt).astype(int)
    coarse = ~linear
    np.testing.assert_allclose(m.msd[coarse], exact_msd.msd[lag[coarse]], rtol=0.01)
    # and with the random walk's 3 s² τ (s = 0.1 nm per frame) within the statistical error
    np.testing.assert_allclose(m.msd[coarse], 0.03 * lag[coarse], rtol=0.15)
    # on the VACF a coarse lag is the triangle-weighted mean over the window: white noise
    # velocities give zero there too
    assert np.abs(c.vacf[coarse]).max() < 0.05 * c.vacf[0]


def test_multiple_tau_coarse_lags_within_the_coarse_graining_error():
    """A curved MSD (an Ornstein–Uhlenbeck position, MSD = 2σ²(1 − e^{−τ/τ_c})): each coarse lag
    is the triangle-weighted mean of the exact MSD over its window, ± the statistical noise."""
    rng = np.random.default_rng(13)
    n, n_frames, n_lags, dt, tau_c = 200, 3000, 300, 1.0, 60.0
    a = np.exp(-dt / tau_c)
    x = rng.normal(size=(n, 3))
    msd = MeanSquaredDisplacement(n, n_lags, dt)
    frames = np.empty((n_frames, n, 3))
    for f in range(n_frames):
        frames[f] = x
        msd.accumulate(x)
        x = a * x + np.sqrt(1.0 - a * a) * rng.normal(size=(n, 3))
    res = msd.result()
    exact, _ = msd_vacf_from_trajectory(frames, None, dt, n_lags + 64)
    for tau, b, value in zip(res.lag_time, res.block_samples, res.msd, strict=True):
        lag = round(tau / dt)
        d = np.arange(-b + 1, b)
        weights = (b - np.abs(d)) / b**2
        smoothed = float(weights @ exact.msd[lag + d]) if b > 1 else exact.msd[lag]
        assert value == pytest.approx(smoothed, rel=0.01, abs=1e-12)


def test_multiple_tau_bit_identical_across_thread_counts_and_kernels():
    from mzdpd.analysis import correlation

    n = correlation.PARALLEL_FROM_PARTICLES  # the threaded kernel on 2 threads
    x = _random_walk(n, 140, 14)
    types = np.arange(n) % 3
    before = numba.get_num_threads()
    results = []
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            # short time blocks, so that they merge pairwise during the run
            kwargs = {"types": types, "linear_lags": 16}
            kwargs.update(n_time_blocks=4, time_block_frames=10)
            msd = MeanSquaredDisplacement(n, 200, 0.1, **kwargs)
            vacf = VelocityAutocorrelation(n, 200, 0.1, **kwargs)
            for f in x:
                msd.accumulate(f)
                vacf.accumulate(f)
            results.append((msd.result(), vacf.result()))
    finally:
        numba.set_num_threads(before)
    (m1, v1), (m2, v2) = results
    assert (m1.block_samples > 1).any()
    assert m1.time_block_frames == 40  # 10 → 20 → 40 frames: two merges
    for name in ("msd", "msd_by_type", "subset_msd", "time_block_msd", "time_block_msd_by_type"):
        np.testing.assert_array_equal(getattr(m1, name), getattr(m2, name))
    for name in ("vacf", "vacf_by_type", "subset_vacf", "time_block_vacf"):
        np.testing.assert_array_equal(getattr(v1, name), getattr(v2, name))


# ---------------------------------------------------------------------------------------------
# Time blocks of the streaming correlators
# ---------------------------------------------------------------------------------------------


def test_time_blocks_add_up_to_the_run_and_are_the_origins_in_each_block():
    n, n_frames, n_lags, dt = 15, 700, 60, 0.1
    x = _random_walk(n, n_frames, 21)
    v = np.diff(x, axis=0, prepend=x[:1])
    types = np.arange(n) % 2
    runs = {}
    for n_blocks in (1, 4, 16):
        kwargs = {"types": types, "n_time_blocks": n_blocks, "time_block_frames": 30}
        msd = MeanSquaredDisplacement(n, n_lags, dt, **kwargs)
        vacf = VelocityAutocorrelation(n, n_lags, dt, **kwargs)
        for xf, vf in zip(x, v, strict=True):
            msd.accumulate(xf)
            vacf.accumulate(vf)
        runs[n_blocks] = (msd.result(), vacf.result())
    one_msd, one_vacf = runs[1]
    for n_blocks, (m, c) in runs.items():
        # the blocks' origins and (origin-weighted) curves add up to the run's
        np.testing.assert_array_equal(m.time_block_n_origins.sum(axis=0), m.n_origins)
        back = (m.time_block_n_origins * m.time_block_msd).sum(axis=0) / m.n_origins
        np.testing.assert_allclose(back, m.msd, rtol=1e-12, atol=1e-15)
        back = (c.time_block_n_origins * c.time_block_vacf).sum(axis=0) / c.n_origins
        np.testing.assert_allclose(back, c.vacf, rtol=1e-12, atol=1e-15)
        per_type = (m.time_block_n_origins * m.time_block_msd_by_type).sum(axis=1) / m.n_origins
        np.testing.assert_allclose(per_type, m.msd_by_type, rtol=1e-12, atol=1e-15)
        # and the run's curves are those of one block, to rounding
        np.testing.assert_allclose(m.msd, one_msd.msd, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(m.subset_msd, one_msd.subset_msd, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(c.vacf, one_vacf.vacf, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(m.n_origins, one_msd.n_origins)
        # 700 frames in at most n_blocks blocks, starting from 30 frames, doubling at a merge
        frames = m.time_block_frames
        merges = 0 if n_blocks == 1 else math.ceil(math.log2(700 / 30 / n_blocks))
        assert frames == 30 * 2**merges
        assert m.time_block_msd.shape == (n_blocks, m.lag_time.size)
    # a block's linear lags are the multiple-origin MSD over the origins inside it, exactly
    m = runs[4][0]
    frames = m.time_block_frames
    for b in range(4):
        for k in range(1, 32):
            origins = np.arange(b * frames, min((b + 1) * frames, n_frames - k))
            if origins.size == 0:
                assert m.time_block_n_origins[b, k] == 0
                continue
            direct = np.mean(np.sum((x[origins + k] - x[origins]) ** 2, axis=-1))
            assert m.time_block_n_origins[b, k] == origins.size
            assert m.time_block_msd[b, k] == pytest.approx(direct, rel=1e-12)
    with pytest.raises(ValueError, match="n_time_blocks"):
        MeanSquaredDisplacement(n, n_lags, dt, n_time_blocks=3)


def test_push_arguments_let_a_caller_push_frames_itself():
    """A compiled loop that calls the push kernel on the correlator's state arrays
    (push_arguments) gets the curves of accumulate(), bit for bit, time blocks included."""
    from mzdpd.kernels.correlators import multiple_tau_push_serial

    x = _random_walk(12, 300, 23)
    by_method, by_kernel = (MeanSquaredDisplacement(12, 50, 0.1, n_time_blocks=4) for _ in "ab")
    for f in x:
        by_method.accumulate(f)
        assert multiple_tau_push_serial(f, True, *by_kernel.push_arguments())
    a, b = by_method.result(), by_kernel.result()
    assert by_kernel.n_frames == 300 and by_kernel.time_block_frames == a.time_block_frames
    for name in ("msd", "subset_msd", "time_block_msd", "time_block_n_origins"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_time_block_error_of_d_covers_independent_runs():
    """Random walkers that share a common random displacement (a collective motion, as the
    centre-of-mass wander of a small periodic box): the particle subsets see only the walkers'
    own noise and understate the scatter of D between independent runs; the time blocks see it
    all. Known D = (s² + c²)/(2 Δt)."""
    n, n_frames, n_lags, dt, s, c = 40, 6000, 100, 0.1, 0.1, 0.1
    d_true = (s**2 + c**2) / (2 * dt)
    rows = []
    for seed in range(12):
        rng = np.random.default_rng(100 + seed)
        steps = rng.normal(0.0, s, (n_frames, n, 3)) + rng.normal(0.0, c, (n_frames, 1, 3))
        x = np.cumsum(steps, axis=0)
        msd = MeanSquaredDisplacement(n, n_lags, dt)
        for f in x:
            msd.accumulate(f)
        res = msd.result()
        fit, blocks = diffusion_with_time_blocks(res)
        subsets = diffusion_coefficient(res)
        assert 8 <= blocks.n_blocks <= 16  # merged pairwise from 160-frame blocks
        assert blocks.block_ps == pytest.approx(res.time_block_frames * dt)
        assert fit.error_method.startswith("time blocks")
        rows.append((fit.D, fit.D_error, subsets.D_error))
    d, err, err_subsets = (np.array(col) for col in zip(*rows, strict=True))
    assert abs(d.mean() - d_true) < 4 * d.std(ddof=1) / math.sqrt(d.size)

    def chi2_per_dof(errors: np.ndarray) -> float:
        w = 1.0 / errors**2
        mean = (w * d).sum() / w.sum()
        return float(((d - mean) ** 2 * w).sum() / (d.size - 1))

    # 11 dof: χ²/dof lies in [0.3, 2.0] with > 98 % probability for errors that describe the
    # scatter (the Student-t factor makes the block errors about 6 % generous)
    assert 0.3 < chi2_per_dof(err) < 2.0
    assert chi2_per_dof(err_subsets) > 3.0


def test_time_blocks_of_a_short_run_give_no_error():
    x = _random_walk(10, 400, 22)
    msd = MeanSquaredDisplacement(10, 100, 0.1)  # blocks of 160 frames: 2 complete, 1 partial
    for f in x:
        msd.accumulate(f)
    blocks = diffusion_msd_time_blocks(msd.result())
    assert blocks.n_blocks == 2 and math.isfinite(blocks.error)
    msd = MeanSquaredDisplacement(10, 100, 0.1)
    for f in x[:300]:
        msd.accumulate(f)
    res = msd.result()
    blocks = diffusion_msd_time_blocks(res)
    assert blocks.n_blocks == 1 and math.isnan(blocks.error)
    fit, _ = diffusion_with_time_blocks(res)
    assert fit.error_method == "particle subsets"  # what there is without two blocks


def test_rdf_blocks_stay_bounded_and_contiguous():
    # 128 frames: the sub-blocks merge twice (64 -> 32 of 2 -> ... 32 of 4 frames); 4 blocks
    # are then exactly the 4 contiguous quarters of the run.
    rng = np.random.default_rng(12)
    n, box = 60, np.full(3, 4.0)
    types = np.zeros(n, dtype=np.int64)
    rdf = RadialDistribution(1, 1.5, 6)
    per_frame = []
    sizes = []
    for _ in range(128):
        x = rng.uniform(0.0, 4.0, (n, 3))
        rdf.accumulate(x, box, types)
        one = RadialDistribution(1, 1.5, 6)
        one.accumulate(x, box, types)
        per_frame.append(one.result().g[0, 0])
        sizes.append(rdf._blocks.nbytes)
    assert max(sizes[64:]) <= max(sizes[:64])  # bounded: the sub-blocks merge instead of growing
    res = rdf.result(n_blocks=4)
    per_frame = np.array(per_frame)
    np.testing.assert_allclose(res.g[0, 0], per_frame.mean(0), rtol=1e-12)
    quarters = per_frame.reshape(4, 32, -1).mean(1)
    expected = np.std(quarters, axis=0, ddof=1) / 2.0
    np.testing.assert_allclose(res.g_error[0, 0], expected, rtol=1e-10)

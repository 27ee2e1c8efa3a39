"""The IBI stop and run-length rule (issue 17), driven through the rule itself on synthetic
(error, noise) sequences, and the per-bin damping and peak-keeping smoothing of the update."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest

from mzdpd.estimators.ibi.stopping import IterationErrors, StopRule, first_shell_end
from mzdpd.estimators.ibi.update import (
    damp_oscillations,
    noise_weighted_blend,
    running_mean,
    savitzky_golay,
)
from mzdpd.estimators.rdf import EstimatorError

BASE, MAX = 1000, 8000


def drive(rule: StopRule, error_of, floor: float = 0.002, sigma_1000: float = 0.01):
    """Run the rule on a synthetic IBI: iteration k's error is ``error_of(k)`` plus Gaussian
    noise σ = sigma_1000 √(1000 / n_k) (a run of n_k steps), its floor ``floor``. Returns the
    status, the history and the run lengths."""
    rng = np.random.default_rng(1)
    history: list[IterationErrors] = []
    while True:
        n = rule.next_steps(history)
        s = sigma_1000 * math.sqrt(BASE / n)
        e = error_of(len(history)) + s * rng.standard_normal()
        history.append(
            IterationErrors((e,), (floor + s,), (s,), e, s, production_steps=n, total_steps=n)
        )
        status = rule.status(history)
        if status is not None:
            return status, history
        assert len(history) < 10_000


def rule(**kw) -> StopRule:
    opts = dict(base_steps=BASE, max_steps=MAX, max_iterations=200)
    opts.update(kw)
    return StopRule(**opts)


def test_does_not_stop_while_the_error_falls_by_more_than_the_noise_of_the_difference():
    """The issue's case: an error that falls by ~0.005 per iteration with a run noise 0.01 at
    the base length. The old rule (target noise 0.0145) stalls at once; the new rule lengthens
    the runs and follows the fall to the floor."""
    fall = lambda k: max(0.011, 0.11 - 0.005 * k)  # noqa: E731
    status, history = drive(rule(), fall)
    old, old_history = drive(rule(rule="target_noise", target_noise=(0.0145,)), fall)
    assert old == "stalled" and len(old_history) <= 5
    assert status == "converged", [round(h.aggregate, 4) for h in history]
    # it converged where the floor is, ~15+ iterations in: near the end of the true fall
    assert len(history) >= 15
    assert history[-1].production_steps > BASE  # the runs grew as the steps got small


def test_never_stops_as_stalled_before_the_runs_are_longest_and_flat():
    """Checked at every prefix of a fall slower than the base noise: while some of the last two
    steps exceed σ_diff, or the runs are not yet at their longest, the status is not stalled."""
    r = rule()
    _, history = drive(r, lambda k: max(0.03, 0.2 - 0.004 * k))
    for k in range(2, len(history)):
        h = history[: k + 1]
        if r.status(h) == "stalled":
            assert h[-1].production_steps == h[-2].production_steps == MAX
            assert h[-3].production_steps == MAX
            for j in (k, k - 1):
                d = h[j - 1].error[0] - h[j].error[0]
                assert d <= math.hypot(h[j].sigma[0], h[j - 1].sigma[0])
            fall = h[k - 3].error[0] - h[k].error[0]
            assert fall <= math.hypot(h[k - 3].sigma[0], h[k].sigma[0])


def test_a_flat_error_above_the_floor_stalls_after_the_runs_reach_their_maximum():
    """A residual that does not move (a cutoff inside the structure): the runs double to the
    maximum, then it stops as stalled, long before max_iterations."""
    status, history = drive(rule(), lambda k: 0.08)
    steps = [h.production_steps for h in history]
    assert status == "stalled", steps
    assert steps[-1] == steps[-2] == MAX
    assert steps == sorted(steps) and steps[0] == BASE
    assert len(history) < 20


def test_a_slow_fall_within_the_noise_per_step_is_not_a_stall():
    """At the longest runs, ε falling by 0.8 σ_diff per iteration: no single step is beyond
    the noise of the difference (the rule of two steps alone stalled here), but the fall over
    three iterations is 2.4 σ_diff, so the rule goes on; the same history wandering by
    ± 0.3 σ_diff stalls."""
    s = 0.001
    d = math.hypot(s, s)

    def hist(errors):
        return [IterationErrors((e,), (1e-4,), (s,), e, s, MAX, MAX) for e in errors]

    falling = [0.1 - 0.8 * d * j for j in range(5)]
    wandering = [0.1 + 0.3 * d * (-1) ** j for j in range(5)]
    assert rule().status(hist(falling)) is None
    assert all(a - b < d for a, b in itertools.pairwise(falling))  # each step
    assert rule().status(hist(wandering)) == "stalled"


def test_budgets_are_honoured():
    """A slow endless fall stops at max_iterations; with a step budget at max_steps, having
    spent at least the budget and less than the budget plus one longest run."""
    slow = lambda k: 0.5 * math.exp(-0.01 * k) + 0.3  # noqa: E731
    status, history = drive(rule(max_iterations=12, growth_sigmas=0.0), slow, sigma_1000=1e-4)
    assert status == "max_iterations" and len(history) == 12
    status, history = drive(rule(max_total_steps=30_000), slow, sigma_1000=1e-4)
    spent = sum(h.total_steps for h in history)
    assert status == "max_steps"
    assert 30_000 <= spent < 30_000 + MAX


def test_diverged_needs_growth_beyond_the_noise():
    """Three rises by less than σ_diff are noise, three rises by 10 σ_diff diverge."""
    r = rule()

    def hist(errors, s):
        return [IterationErrors((e,), (1e-4,), (s,), e, s, BASE, BASE) for e in errors]

    rising = [0.1, 0.11, 0.12, 0.13]
    assert r.status(hist(rising, 0.001)) == "diverged"
    assert r.status(hist(rising, 0.05)) != "diverged"


def test_run_length_doubles_only_when_the_step_is_within_the_noise():
    r = rule()

    def two(e0, e1, s, n=BASE):
        return [IterationErrors((e,), (1e-4,), (s,), e, s, n, n) for e in (e0, e1)]

    assert r.next_steps(two(0.2, 0.1, 0.001)) == BASE  # a step of 70 σ_diff: keep
    assert r.next_steps(two(0.2, 0.199, 0.001)) == 2 * BASE  # 0.7 σ_diff: double
    assert r.next_steps(two(0.2, 0.199, 0.001, n=MAX)) == MAX  # capped


def test_run_length_grows_on_a_visible_step_only_near_the_floor():
    """A step of 2 σ_diff far above the floor (ε = 50 noise) keeps the run short: the residual
    steers the update and a longer run buys nothing; the same step within reach of the floor
    (ε = 2.5 noise <= 1.5 x 2 noise) doubles it; an invisible step (0.5 σ_diff) doubles it
    anywhere, so that a stall can be seen (growth_reach = 1.5; the default inf grows on
    2 σ_diff everywhere)."""
    r = rule(growth_reach=1.5)
    s = 0.001
    step = 2.0 * math.hypot(s, s)

    def two(e1, noise, d):
        return [IterationErrors((e,), (noise,), (s,), e, s, BASE, BASE) for e in (e1 + d, e1)]

    assert r.next_steps(two(0.05, 0.001, step)) == BASE
    assert r.next_steps(two(0.0025, 0.001, step)) == 2 * BASE
    assert r.next_steps(two(0.05, 0.001, 0.25 * step)) == 2 * BASE
    assert rule(growth_reach=0.0).next_steps(two(0.0025, 0.001, step)) == BASE
    assert rule().next_steps(two(0.05, 0.001, step)) == 2 * BASE


def test_damping_halves_alpha_only_where_the_update_oscillates():
    a = np.ones(5)
    # bins: same sign, flip, flip that shrank to a fifth (a dying overshoot), not updated, same
    now, before = np.array([1, -1, 0.2, 0, -1]), np.array([1, 1, -1, 1, -1])
    a1 = damp_oscillations(a, now, before, alpha_min=0.1)
    np.testing.assert_array_equal(a1, [1, 0.5, 1, 1, 1])
    regrown = damp_oscillations(a1, now, now, alpha_min=0.1, alpha_max=1.0)
    np.testing.assert_array_equal(regrown, [1, 0.625, 1, 1, 1])
    a2 = a1
    for _ in range(10):
        a2 = damp_oscillations(a2, np.array([-1] * 5), np.array([1] * 5), alpha_min=0.1)
    np.testing.assert_allclose(a2, 0.1)


def test_overrelaxation_grows_alpha_where_the_residual_keeps_its_sign_and_rests_elsewhere():
    """alpha_max = 2 alpha: a bin whose residual keeps its sign beyond the noise for many
    iterations (IBI under-correcting: a dense fluid's first shell) reaches 2 alpha and no more; a
    bin that flips is still halved; once a bin's residual is within the noise (0) its alpha goes
    back to alpha, never below what damping left."""
    a = np.ones(3)
    kept, flip = np.array([1.0, 1.0, 1.0]), np.array([1.0, -1.0, 0.0])
    for _ in range(10):
        a = damp_oscillations(a, kept, kept, alpha_min=1 / 64, alpha_max=2.0, alpha_rest=1.0)
    np.testing.assert_allclose(a, 2.0)
    a = damp_oscillations(a, flip, kept, alpha_min=1 / 64, alpha_max=2.0, alpha_rest=1.0)
    np.testing.assert_allclose(a, [2.0, 1.0, 1.6])  # kept (capped), halved, resting
    for _ in range(10):
        a = damp_oscillations(a, flip * 0, flip, alpha_min=1 / 64, alpha_max=2.0, alpha_rest=1.0)
    np.testing.assert_allclose(a, [1.0, 1.0, 1.0])
    low = damp_oscillations(np.array([0.25]), np.zeros(1), np.ones(1), alpha_min=0.01,
                            alpha_max=2.0, alpha_rest=1.0)  # fmt: skip
    assert low[0] == 0.25  # resting never raises a damped bin


def test_noise_weighted_blend_keeps_a_many_sigma_update_and_smooths_the_noise():
    """The Wiener weight w = max(0, 1 − σ²/raw²): an update of 10 σ is kept within 1 % of it
    (the first peak far from its target is not rounded by the smoothing); an update within its
    σ is replaced by the smoothed one; in between the weight is the formula's. On white noise
    of the stated σ around a smooth update, the blend removes much of the noise (its rms
    deviation from the truth is below 0.75 of the raw's)."""
    raw = np.array([10.0, 0.5, -0.8, 2.0, 0.0])
    smooth = np.array([7.0, 0.1, 0.1, 1.0, 0.3])
    sigma = np.ones(5)
    out = noise_weighted_blend(raw, smooth, sigma)
    assert abs(out[0] - raw[0]) < 0.01 * raw[0]
    np.testing.assert_allclose(out[[1, 2, 4]], smooth[[1, 2, 4]])
    assert out[3] == pytest.approx(0.75 * 2.0 + 0.25 * 1.0)
    rng = np.random.default_rng(3)
    x = np.linspace(0, 1, 400)
    truth = 0.3 * np.sin(2 * np.pi * x)
    s = 0.2 * np.ones_like(x)
    dev_raw, dev_blend = [], []
    for _ in range(20):
        noisy = truth + s * rng.standard_normal(x.size)
        blend = noise_weighted_blend(noisy, savitzky_golay(noisy, 15), s)
        dev_raw.append(np.sqrt(np.mean((noisy - truth) ** 2)))
        dev_blend.append(np.sqrt(np.mean((blend - truth) ** 2)))
    assert np.mean(dev_blend) < 0.75 * np.mean(dev_raw), (np.mean(dev_blend), np.mean(dev_raw))


def test_first_shell_ends_at_the_first_minimum_of_a_liquid_g():
    """A liquid-like g = 1 + A e^{−r/ξ} cos(2π (r − r_p)/λ) beyond a hard core (first peak at
    r_p = 1, first minimum at r_p + λ/2 = 1.5 nm), with bin noise: the first shell ends within
    two bins of 1.5 nm; a g without a peak above 1 has no shell."""
    dr = 0.02
    r = (np.arange(150) + 0.5) * dr
    g = np.where(r > 0.8, 1 + 0.8 * np.exp(-(r - 1.0) / 0.8) * np.cos(2 * np.pi * (r - 1.0)), 0.0)
    noisy = g + 0.01 * np.random.default_rng(0).standard_normal(r.size)
    end = first_shell_end(r, noisy)
    assert end == pytest.approx(1.5, abs=2 * dr)
    assert first_shell_end(r, noisy, r_end=2.5) == end
    assert first_shell_end(r, np.where(r > 0.8, 1.0 - 0.5 * np.exp(-(r - 0.8)), 0.0)) is None


def test_smoothing_keeps_the_height_of_a_peak_the_running_mean_flattens():
    """A Gaussian first peak of ln(g/g_t) (4 bins wide) keeps its height within 3 % under the
    local-cubic smoothing over 7 bins; the running mean over 7 bins lowers it by > 8 %."""
    x = np.arange(60, dtype=float)
    peak = np.exp(-0.5 * ((x - 20) / 4.0) ** 2)
    assert abs(savitzky_golay(peak, 7)[20] - 1.0) < 0.03
    assert running_mean(peak, 7)[20] < 0.92


@pytest.mark.parametrize("bad", [dict(base_steps=0), dict(base_steps=MAX + 1)])
def test_bad_rule_settings(bad):
    with pytest.raises(ValueError):
        rule(**bad)


def test_noise_floor_is_the_mean_error_of_two_noisy_copies_over_any_range():
    """rdf_error's noise is E[ε] when g and g_target differ only by independent Gaussian bin
    noise (σ and σ_t per bin), over the whole range and over a sub-range (the first shell) alike,
    and σ_ε bounds the scatter of ε between draws (first order: |g − g_t| moves by at most the
    bin noise of g)."""
    from mzdpd.estimators.ibi.stopping import rdf_error

    rng = np.random.default_rng(7)
    r = (np.arange(80) + 0.5) * 0.075
    g_true = 1.0 + 0.4 * np.exp(-(((r - 1.2) / 0.3) ** 2))
    s, s_t = 0.02 + 0.01 * r, 0.015 * np.ones_like(r)
    shell = r < 3.5
    for bins in (None, shell):
        eps, expected, sigma = [], [], []
        for _ in range(400):
            g_t = g_true + s_t * rng.standard_normal(r.size)
            g = g_true + s * rng.standard_normal(r.size)
            e = rdf_error(g, s, g_t, s_t, 0.075, bins)
            eps.append(e.error)
            expected.append(e.noise)
            sigma.append(e.sigma)
        assert np.mean(eps) == pytest.approx(np.mean(expected), rel=0.03)
        assert 0.3 * np.mean(sigma) < np.std(eps) < 1.5 * np.mean(sigma)
    e_shell = rdf_error(g, s, g_t, s_t, 0.075, shell)
    e_cut = rdf_error(g[shell], s[shell], g_t[shell], s_t[shell], 0.075)
    assert e_shell == e_cut


def test_check_range_keeps_a_run_open_until_that_range_is_within_its_own_noise():
    """A g that misses its target only in the first shell: within 2 x noise over [0, r_c)
    (converged with ``check_ranges = ()``), but not over [0, 1.5) nm, where ε and its noise are
    both measured over that range alone; a check range there keeps the run open, and so does
    the default, the first shell [0, first minimum of g_target) (here where the peak has
    decayed to 1, 1.6–2 nm)."""
    from mzdpd.estimators.ibi import IterativeBoltzmannInversion
    from mzdpd.estimators.ibi.records import IBIIteration, IBIPairRecord

    r = (np.arange(60) + 0.5) * 0.05
    g_t = np.where(r > 0.6, 1.0 + 0.3 * np.exp(-(((r - 1.1) / 0.2) ** 2)), 0.0)
    s = np.where(g_t > 0, 0.01, 0.0)
    g = g_t + np.where((r >= 1.0) & (r < 1.3), 0.15, 0.0)

    def record(ibi):
        e, noise = ibi.pair_error(0, g, s)
        grid, u = ibi.grid, ibi.initial_potential
        pair = IBIPairRecord("A", "A", grid, u, u, g, s, e, noise, 10)
        return IBIIteration(0, (pair,), e, noise, 0.0, 0.0, 0.0, 1000, 100)

    statuses = {}
    cutoff = 2.95
    for ranges in ((), ((0.0, 1.5),), None):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ibi = IterativeBoltzmannInversion(r, g_t, s, 1.0, cutoff, check_ranges=ranges)
        rec = record(ibi)
        statuses[ranges] = ibi.stop_rule.status(ibi.history([rec]))
    assert ibi.ranges[0][0] == (0.0, cutoff)
    assert 1.6 < ibi.ranges[0][1][1] < 2.1, ibi.ranges
    whole = ibi.error_in_range(g, s, 0.0, cutoff)
    shell = ibi.error_in_range(g, s, 0.0, 1.5)
    assert whole.ratio <= 2.0 < shell.ratio, (whole, shell)
    assert statuses[()] == "converged"
    assert statuses[((0.0, 1.5),)] is None
    assert statuses[None] is None
    with pytest.raises(EstimatorError, match="check range"):
        IterativeBoltzmannInversion(r, g_t, s, 1.0, 2.5, check_ranges=[(3.5, 4.0)])

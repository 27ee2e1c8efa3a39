"""Estimator edge cases (issue #6): RDFs with empty bins, Boltzmann inversion across a gap,
force matching with a nearly singular basis, Green–Kubo on too short a trajectory and IBI that
diverges. Each must give a correct answer or stop (or warn) with a reason naming the bins, the
lags or the iteration; never inf or NaN silently."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.analysis import RadialDistribution
from mzdpd.dpd.engine import DPDEngine, SimulationBlowUp, State
from mzdpd.estimators.boltzmann import boltzmann_inversion
from mzdpd.estimators.force_matching import ForceMatching
from mzdpd.estimators.friction import GreenKuboFriction, GreenKuboWarning
from mzdpd.estimators.ibi import IterativeBoltzmannInversion
from mzdpd.estimators.rdf import EstimatorError, EstimatorWarning
from mzdpd.io.h5md import PairForceSeries

A, RC, KT = 25.0, 1.0, 1.0


pytestmark = pytest.mark.usefixtures("one_numba_thread")

# ---- RDF and Boltzmann inversion -------------------------------------------------------------


def test_rdf_with_empty_bins_is_zero_there_without_warnings():
    """3 particles of 2 types, and a type with 1 particle (no pair of its own): empty bins and
    empty type pairs give g = 0 and g_error = 0, no 0/0, no warning."""
    rng = np.random.default_rng(1)
    rdf = RadialDistribution(2, 2.4, 48)
    box = np.full(3, 5.0)
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        for _ in range(20):
            rdf.accumulate(rng.random((3, 3)) * 5.0, box, np.array([0, 0, 1]))
        res = rdf.result(5)
    for a in (res.g, res.g_error, res.coordination):
        assert np.all(np.isfinite(a))
    assert np.all(res.g[1, 1] == 0.0) and np.all(res.g_error[1, 1] == 0.0)
    g = res.g[0, 0]
    assert 20 < np.count_nonzero(g == 0.0) < 48  # 20 frames of one A–A pair: mostly empty
    # each frame puts its one A–A pair in one bin: Σ_k g_k V_k / V = 1 per frame (within r_max)
    filled = res.g[0, 0] * rdf.shell_volume / 125.0
    assert filled.sum() <= 1.0 + 1e-12
    # Boltzmann inversion of this RDF refuses (it never takes log 0), naming the bin
    with pytest.raises(
        EstimatorError, match=r"boltzmann_inversion: g\(1\.975 nm\) = .* cutoff 2 nm"
    ):
        boltzmann_inversion(res.r, g, res.g_error[0, 0], KT, cutoff=2.0)


def test_boltzmann_inversion_across_a_gap_of_empty_bins_warns_naming_them():
    dr = 0.03
    r = (np.arange(50) + 0.5) * dr
    g = np.where(r < 0.3, 0.0, 1.0 + 0.3 * np.exp(-(((r - 0.5) / 0.1) ** 2)))
    g[20:23] = 0.0  # a shell no sample reached, between the first peak and the cutoff
    with (
        warnings.catch_warnings(),
        pytest.warns(EstimatorWarning, match=r"cut off from the cutoff by 3 empty") as record,
    ):
        warnings.simplefilter("error", RuntimeWarning)  # never log(0)
        table = boltzmann_inversion(r, g, np.full_like(g, 0.01), KT, cutoff=1.2)
    message = str(record[0].message)
    assert "bins 20-22, r = 0.615 to 0.675 nm" in message
    assert "10 reliable bins at r = 0.315 to 0.585 nm" in message
    assert math.isclose(table.valid_from, r[23])
    for a in (table.potential, table.force, table.potential_error, table.force_error):
        assert np.all(np.isfinite(a))
    assert table.warnings == (message,)
    # an isolated noisy bin inside the core (test_estimators) stays a note, not a warning
    g_core = g.copy()
    g_core[20:23] = g[20:23] = 1.0
    g_core[5] = 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        boltzmann_inversion(r, g_core, np.full_like(g, 0.01), KT, cutoff=1.2)


# ---- force matching --------------------------------------------------------------------------


def conservative_frames(states):
    engine = DPDEngine(gw_model(0.0), integrator="nve", dt=0.02, kT=KT, seed=1)
    return [(s.positions, s.box, s.types, engine.forces(s)) for s in states]


def test_force_matching_with_every_distance_in_one_bin_is_refused():
    """Dimers at exactly 0.5 nm: f is known at one r only; a plain fit used to return a
    spline that claimed f on [0.5, r_c] (0.2 at 0.8 nm, exact 5)."""
    rng = np.random.default_rng(2)
    states = []
    for _ in range(30):
        c = rng.random(3) * 4.0
        u = rng.standard_normal(3)
        states.append(State([c, c + 0.5 * u / np.linalg.norm(u)], np.zeros((2, 3)), 4.0, [0, 0]))
    fm = ForceMatching(("A",), RC, 12)
    for frame in conservative_frames(states):
        fm.accumulate(*frame)
    with pytest.raises(EstimatorError) as info:
        fm.solve()
    message = str(info.value)
    assert "pair A-A" in message and "30 pairs over 30 frames" in message
    assert "seen at r = 0.5 to 0.5 nm" in message and "smoothing > 0" in message


def test_force_matching_with_too_many_knots_is_refused_naming_a_number_that_works():
    rng = np.random.default_rng(3)
    states = [State.random(gw_model(), [96], 4.0, KT, s) for s in range(2)]
    frames = [
        (p, b, t, f + rng.normal(scale=5.0, size=f.shape))
        for p, b, t, f in conservative_frames(states)
    ]
    fm = ForceMatching(("A",), RC, 400)
    for frame in frames:
        fm.accumulate(*frame)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimatorWarning)  # 2 frames: residual errors
        with pytest.raises(EstimatorError, match=r"use at most n_knots = (\d+) \(now 400\)") as e:
            fm.solve()
    message = str(e.value)
    assert "583 pairs over 2 frames, seen at r = 0.08813 to 0.9993 nm" in message
    n_knots = int(re.search(r"n_knots = (\d+)", message).group(1))
    r_from = float(re.search(r"determine f from about ([0-9.]+) nm", message).group(1))
    assert 2 < n_knots < 40 and r_from == pytest.approx(0.544, abs=1e-3)
    # the advice works: the fit with that many knots is determined from about r_from
    fewer = ForceMatching(("A",), RC, n_knots)
    for frame in frames:
        fewer.accumulate(*frame)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimatorWarning)
        table = fewer.solve().table("A", "A")
    data = (table.r >= table.valid_from) & (table.r < 0.95)
    assert table.valid_from <= r_from + 0.1 and np.all(np.isfinite(table.force))
    z = (table.force - A * (1 - table.r))[data] / table.force_error[data]
    assert np.median(np.abs(z)) < 3.0
    # smoothing instead: a regularised result, stated as such
    smooth = ForceMatching(("A",), RC, 400, smoothing=1e-3)
    for frame in frames:
        smooth.accumulate(*frame)
    with pytest.warns(EstimatorWarning, match=r"set as much by the smoothing \(0\.001\)"):
        result = smooth.solve()
    t = result.table("A", "A")
    assert np.all(np.isfinite(t.force)) and np.all(np.isfinite(t.force_error))


# ---- Green–Kubo ------------------------------------------------------------------------------


def ar1_pairs(n_pairs: int, n_frames: int, tau: float, sigma: float = 3.0, dt: float = 0.05):
    """Static pairs with an AR(1) force of correlation time τ frames (see test_green_kubo):
    γ = Δt σ² (1 + a)/(2 (1 − a)), a = e^{−1/τ}, k_BT = 1."""
    rng = np.random.default_rng(1)
    r = rng.uniform(0.1, 0.45, n_pairs)
    e = rng.normal(size=(n_pairs, 3))
    e /= np.linalg.norm(e, axis=1)[:, None]
    base = rng.uniform(0.0, 20.0, (n_pairs, 3))
    pos = np.empty((2 * n_pairs, 3))
    pos[0::2] = base + r[:, None] * e
    pos[1::2] = base
    a = math.exp(-1.0 / tau)
    x = np.empty((n_frames, n_pairs, 3))
    x[0] = sigma * rng.normal(size=(n_pairs, 3))
    for t in range(1, n_frames):
        x[t] = a * x[t - 1] + math.sqrt(1 - a * a) * sigma * rng.normal(size=(n_pairs, 3))
    pairs = np.stack([np.arange(0, 2 * n_pairs, 2), np.arange(1, 2 * n_pairs, 2)], axis=1)
    pf = PairForceSeries(
        step=np.arange(n_frames) * 10,
        time=np.arange(n_frames) * dt,
        offset=np.arange(n_frames + 1) * n_pairs,
        pairs=np.tile(pairs, (n_frames, 1)),
        values=x.reshape(-1, 3),
        distances=np.tile(r, n_frames),
        units={},
    )
    exact = dt * sigma**2 * (1 + a) / (2 * (1 - a))
    return pf, np.broadcast_to(pos, (n_frames, *pos.shape)), np.full(3, 40.0), exact


def green_kubo(n_frames: int):
    pf, pos, box, exact = ar1_pairs(150, n_frames, tau=8.0)
    gk = GreenKuboFriction(RC, 2, KT, 50)
    gk.accumulate(pf, pos, box)
    return gk.compute(fit=None, warn=False), exact


def test_green_kubo_on_too_short_a_trajectory_names_the_lag_it_needs():
    # 30 frames: the lags run out (lag 29) before the integral of a τ = 8-frame force flattens
    result, _ = green_kubo(30)
    assert not np.any(result.reached_plateau) and np.all(np.isnan(result.friction_parallel))
    message = next(w for w in result.warnings if w.startswith("γ∥"))
    assert "plateau not reached, the trajectory is too short" in message
    assert "up to lag 29, τ = 1.45 ps), so the plateau lies beyond lag 29" in message
    assert "run more than 560 frames" in message and "r = 0–0.5 nm (bins 0)" in message
    # 120 frames: the integral flattens at a lag K*, but 16 blocks of K* + 5 lags need more
    result, _ = green_kubo(120)
    message = next(w for w in result.warnings if w.startswith("γ∥"))
    k = int(re.search(r"flattens at lag K\* = (\d+) \(τ = ", message).group(1))
    assert 29 >= k >= 16  # 2 to 3.6 correlation times of a τ = 8 force
    assert f"need {16 * (k + 5)} frames" in message and "(120 frames" in message
    assert np.isnan(result.friction_parallel[0])
    # long enough: the plateau is reached and holds the exact integral
    result, exact = green_kubo(2000)
    assert result.reached_plateau_parallel[0]
    assert abs(result.friction_parallel[0] / exact - 1) < 0.1
    assert result.plateau_time_parallel[0] >= k * 0.05


def test_green_kubo_warns_through_the_warning_system():
    pf, pos, box, _ = ar1_pairs(150, 30, tau=8.0)
    gk = GreenKuboFriction(RC, 2, KT, 50)
    gk.accumulate(pf, pos, box)
    with pytest.warns(GreenKuboWarning, match=r"plateau lies beyond lag 29"):
        gk.compute(fit="weight")


# ---- IBI -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hard_core_target():
    """An impossible target for density 3: no pair closer than 1.2 nm (packing fraction 2.7)."""
    r = (np.arange(36) + 0.5) * 0.05
    g = np.where(r < 1.2, 0.0, 1.0 + 0.5 * np.exp(-(((r - 1.3) / 0.05) ** 2)))
    start = State.random(gw_model(), [192], 4.0, KT, 1)
    start = DPDEngine(gw_model(), integrator="shardlow", dt=0.02, kT=KT, seed=1).run(start, 200)
    return r, g, np.full_like(g, 0.01), start.state


def run_ibi(target, dt, **options):
    r, g, ge, state = target
    ibi = IterativeBoltzmannInversion(
        r,
        g,
        ge,
        KT,
        1.6,
        alpha=1.0,
        max_iterations=8,
        equilibration_steps=50,
        production_steps=300,
        rdf_interval=10,
        dt=dt,
        **options,
    )
    return ibi.run(state)


def test_ibi_whose_engine_blows_up_stops_keeping_the_best_iteration(hard_core_target):
    """IBI steepens the core edge of an impossible hard-core target each iteration, until the
    engine blows up at dt = 0.08 ps: IBI stops as diverged and keeps its best iteration (it used
    to raise the SimulationBlowUp and lose every iteration). Which iteration blows up depends on
    the chaotic trajectory, and so on the CPU numba compiles for (2 on one machine, 3 on
    another): the test asserts the behaviour, whichever iteration it is."""
    with pytest.warns(EstimatorWarning, match=r"iteration \d+ blew up") as record:
        result = run_ibi(hard_core_target, 0.08)
    message = next(str(w.message) for w in record if "blew up" in str(w.message))
    blown_up = int(re.search(r"iteration (\d+) blew up", message).group(1))
    assert blown_up >= 1  # a blow-up in iteration 0 raises instead (the next test)
    assert result.status == "diverged" and not result.converged
    assert len(result.iterations) == blown_up  # the finished iterations are all kept
    errors = result.errors
    best = int(np.argmin(errors))
    assert result.best_index == best
    assert f"keeping the best iteration {best} (error {errors[best]:.3g})" in message
    assert "DPD run blew up at step" in message and "smaller dt" in message
    table = result.table
    assert np.all(np.isfinite(table.potential)) and np.all(np.isfinite(table.force))
    np.testing.assert_array_equal(table.potential, result.iterations[best].potential)
    # the kept model runs at a suitable dt
    DPDEngine(result.model, integrator="shardlow", dt=0.02, kT=KT, seed=1).run(
        result.final_state, 50
    )


def test_ibi_that_blows_up_in_its_first_iteration_raises_naming_it(hard_core_target):
    with pytest.raises(SimulationBlowUp, match=r"IBI iteration 0 \(no iteration finished"):
        run_ibi(hard_core_target, 0.12)


def test_ibi_on_an_impossible_target_stops_and_says_so(hard_core_target):
    # runs may double once (to 600 steps): the stall rule needs three runs at the longest
    # length, and the default budget of engine steps (max_iterations runs of the first length)
    # may be spent first; either way it stops, not converged, and says why
    stop = r"IBI stalled at error|IBI did not converge in the budget of 2800 engine steps"
    with pytest.warns(EstimatorWarning, match=stop) as record:
        result = run_ibi(hard_core_target, 0.02, max_production_steps=600)
    assert result.status in ("stalled", "max_steps") and not result.converged
    assert result.best.error > 10 * result.best.error_noise  # far from the target: said
    assert any("pairs not converged: A-A" in str(w.message) for w in record)
    assert any("move estimate.cutoff out" in str(w.message) for w in record)  # what to do


def test_ibi_refuses_a_huge_alpha(hard_core_target):
    r, g, ge, _ = hard_core_target
    with pytest.raises(EstimatorError, match=r"alpha = 50.0 must lie in \(0, 1\]"):
        IterativeBoltzmannInversion(r, g, ge, KT, 1.6, alpha=50.0)

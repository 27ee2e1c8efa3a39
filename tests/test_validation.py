"""Validation package (issue 5): metrics against hand computations and analytic cases, the FFT
MSD/VACF against the engine's streaming correlators, the engine sweep on a tiny Groot–Warren
fluid, figures and the report files."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numba
import numpy as np
import pytest
from cg_models import gw_model

from mzdpd.analysis import (
    MeanSquaredDisplacement,
    VelocityAutocorrelation,
    diffusion_coefficient,
    diffusion_from_msd,
    green_kubo_diffusion,
    msd_vacf_from_trajectory,
    unwrap_positions,
)
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.validation import figures
from mzdpd.validation.metrics import (
    Metric,
    pressure_error,
    rdf_error,
    relative_error,
    speedup,
    stepping_speedup,
    vacf_error,
)
from mzdpd.validation.report import REQUIRED_METRICS, ReportFigure, ReportTable, write_report
from mzdpd.validation.sweep import DT_RULE, SWEEP_COLUMNS, engine_sweep, recommend_dt

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "reference" / "gw_fluid_lammps.json"


@pytest.fixture(scope="module", autouse=True)
def one_numba_thread():
    """One numba thread: the kernels give the same results for any thread count, and on a
    loaded machine spinning parallel kernels are many times slower than a single thread."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


def model_rdf(r: np.ndarray) -> np.ndarray:
    """A liquid-like g(r): zero core, a first peak, decaying oscillation about 1."""
    return (1.0 - np.exp(-((r / 0.35) ** 6))) * (1.0 + 0.3 * np.exp(-r) * np.cos(8.0 * (r - 0.4)))


# ---- RDF error ---------------------------------------------------------------------------------


def test_rdf_error_of_identical_curves_is_zero():
    r = np.linspace(0.01, 1.99, 100)
    g = model_rdf(r)
    m = rdf_error(r, g, g, 1.0, g_cg_err=np.full_like(r, 0.02), g_md_err=np.full_like(r, 0.02))
    assert m.value == 0.0
    assert m.r_max == 1.0
    assert math.isfinite(m.error)
    # the curves agree; the noise floor says what noise alone would give
    assert m.noise_floor > 0.0
    bare = rdf_error(r, g, g, 1.0)
    assert bare.value == 0.0 and math.isnan(bare.error) and math.isnan(bare.noise_floor)


def test_rdf_error_of_g_and_2g_is_one_with_hand_propagated_error():
    r = np.linspace(0.01, 1.99, 100)
    g = model_rdf(r)
    s = 0.01
    m = rdf_error(r, 2.0 * g, g, 1.5, g_cg_err=np.full_like(r, s), g_md_err=np.full_like(r, s))
    assert m.value == pytest.approx(1.0, rel=1e-12)
    # ε = A/B, A = Σ w (g_cg − g_md), B = Σ w g_md: ∂ε/∂g_cg = w/B, ∂ε/∂g_md = −w/B − ε w/B
    grid = r[r <= 1.5]
    grid = np.append(grid, 1.5)  # 1.5 nm lies between two bin centres
    w = np.zeros(grid.size)
    w[:-1] += 0.5 * np.diff(grid)
    w[1:] += 0.5 * np.diff(grid)
    b = float(w @ np.interp(grid, r, g))
    # the end point is interpolated from two bins: propagate onto the bins it came from
    frac = (1.5 - r[74]) / (r[75] - r[74])
    w_bins = w[:-1].copy()
    w_bins[74] += w[-1] * (1 - frac)
    w_bins = np.append(w_bins, w[-1] * frac)
    expected = s / b * math.sqrt(np.sum(w_bins**2) * (1.0 + 4.0))
    assert m.error == pytest.approx(expected, rel=1e-12)


def test_rdf_error_linear_curves_with_r_max_between_points():
    # trapezoid is exact for linear functions: g_md = 1, g_cg = 1 + a r over [r0, r_max]
    r = np.linspace(0.05, 2.0, 40)
    a, r_max = 0.3, 1.23
    m = rdf_error(r, 1.0 + a * r, np.ones_like(r), r_max)
    assert m.value == pytest.approx(a * (r_max + r[0]) / 2.0, rel=1e-12)


def test_rdf_error_interpolates_cg_grid_onto_md_grid():
    r_md = np.linspace(0.02, 1.98, 50)
    r_cg = np.linspace(0.01, 1.99, 199)
    g_md = 1.0 + 0.5 * r_md
    g_cg = 1.1 + 0.5 * r_cg  # linear: interpolation is exact
    m = rdf_error(r_md, g_cg, g_md, 1.5, r_cg=r_cg, g_cg_err=np.full_like(r_cg, 0.01))
    r0 = r_md[0]
    expected = 0.1 * (1.5 - r0) / ((1.5 - r0) + 0.25 * (1.5**2 - r0**2))
    assert m.value == pytest.approx(expected, rel=1e-12)
    assert m.error > 0.0
    with pytest.raises(ValueError, match="r_cg"):
        rdf_error(r_md, g_cg, g_md, 1.5)
    with pytest.raises(ValueError, match="r_max"):
        rdf_error(r_md, g_md, g_md, 2.5)


# ---- scalar errors -----------------------------------------------------------------------------


def test_relative_error_propagation_matches_hand_computation():
    m = relative_error(2.0, 0.1, 2.5, 0.2)
    assert isinstance(m, Metric)
    assert m.value == pytest.approx(0.2, rel=1e-12)
    # δε = √((δx/ref)² + (x δref/ref²)²) = √(0.04² + 0.064²)
    assert m.error == pytest.approx(math.sqrt(0.04**2 + 0.064**2), rel=1e-12)
    assert relative_error(3.0, None, 2.0, None).error == 0.0
    assert math.isnan(relative_error(3.0, math.nan, 2.0, 0.1).error)
    with pytest.raises(ValueError, match="non-zero"):
        relative_error(1.0, 0.1, 0.0, 0.1)


def test_pressure_error_relative_and_scaled():
    assert pressure_error(24.0, 0.1, 23.0, 0.2).value == pytest.approx(1.0 / 23.0, rel=1e-12)
    m = pressure_error(0.5, 0.3, -0.1, 0.4, scale=3.0)
    assert m.value == pytest.approx(0.2, rel=1e-12)
    assert m.error == pytest.approx(0.5 / 3.0, rel=1e-12)


def test_speedup_arithmetic():
    # MD: 3600 CPU s for 100 ps = 36 s/ps; CG: 10 CPU s for 1000 ps = 0.01 s/ps
    m = speedup(3600.0, 100.0, 10.0, 1000.0)
    assert m.value == pytest.approx(3600.0, rel=1e-12)
    assert math.isnan(m.error)
    m = speedup(3600.0, 100.0, 10.0, 1000.0, md_cpu_seconds_error=36.0, cg_cpu_seconds_error=0.2)
    assert m.error == pytest.approx(3600.0 * math.hypot(0.01, 0.02), rel=1e-12)
    with pytest.raises(ValueError, match="cg_simulated_ps"):
        speedup(1.0, 1.0, 1.0, 0.0)


def test_stepping_speedup_parts_and_projection():
    # MD: 800 atoms at 2.0 CPU s/ps; CG: 32 beads at 0.004 CPU s/ps (32 stars of 25 atoms)
    m, parts = stepping_speedup(2.0, 1.0, 800, 0.004, 0.002, 32, n_molecules=32)
    assert m.value == pytest.approx(500.0, rel=1e-12) and math.isnan(m.error)
    assert parts["wall_speedup"] == pytest.approx(500.0, rel=1e-12)
    assert parts["md_cpu_seconds_per_atom_ps"] == pytest.approx(2.0 / 800, rel=1e-12)
    assert parts["cg_cpu_seconds_per_bead_ps"] == pytest.approx(0.004 / 32, rel=1e-12)
    # per particle: the coarse-graining factor 25 atoms per bead taken out
    assert parts["per_particle_ratio"] == pytest.approx(500.0 * 32 / 800, rel=1e-12)
    projection = parts["projection"]
    assert projection["atoms"] == pytest.approx(2.5e6) and projection["beads"] == pytest.approx(1e5)
    assert projection["md_cpu_seconds_per_ps"] == pytest.approx(2.0 * 1e5 / 32, rel=1e-12)
    assert projection["speedup"] == pytest.approx(m.value, rel=1e-12)
    assert "units" in parts and "value" not in parts  # the report keeps the dict whole
    assert parts["definition"].startswith("speed-up = ") and "\n" not in parts["definition"]
    with pytest.raises(ValueError, match="cg_cpu_seconds_per_ps"):
        stepping_speedup(2.0, 1.0, 800, 0.0, 0.0, 32)


# ---- VACF error --------------------------------------------------------------------------------


def test_vacf_error_zero_for_identical_and_scale_free():
    t = np.linspace(0.0, 5.0, 501)
    c = 3.0 * np.exp(-t / 0.4) * np.cos(2.0 * t)
    m = vacf_error(t, c, c)
    assert m.value == 0.0
    # normalised by C(0): a different temperature (C(0) = 3kT/m) alone is no error
    assert vacf_error(t, 1.7 * c, c).value == pytest.approx(0.0, abs=1e-15)
    assert m.t_max_rule == "decay"


def test_vacf_error_of_two_exponentials_is_analytic():
    t = np.linspace(0.0, 6.0, 6001)
    m = vacf_error(t, np.exp(-2.0 * t), np.exp(-t))
    # default window: where e^{−t} first falls below 0.05, t = ln 20
    assert m.t_max == pytest.approx(math.log(20.0), abs=1e-3)
    big_t = m.t_max
    expected = ((1 - math.exp(-big_t)) - (1 - math.exp(-2 * big_t)) / 2) / (1 - math.exp(-big_t))
    assert m.value == pytest.approx(expected, rel=1e-5)
    given = vacf_error(t, np.exp(-2.0 * t), np.exp(-t), t_max=1.0)
    assert given.t_max_rule == "given"
    assert given.value == pytest.approx(
        ((1 - math.exp(-1)) - (1 - math.exp(-2)) / 2) / (1 - math.exp(-1)), rel=1e-5
    )


# ---- MSD, VACF and diffusion from trajectories -----------------------------------------------


def test_random_walk_across_periodic_box_gives_known_diffusion():
    rng = np.random.default_rng(11)
    d_true, dt, box = 0.05, 0.1, 2.0  # nm²/ps, ps, nm
    n_frames, n = 2000, 100
    steps = rng.normal(0.0, math.sqrt(2.0 * d_true * dt), (n_frames, n, 3))
    x = np.cumsum(steps, axis=0) + rng.random((n, 3)) * box
    wrapped = np.mod(x, box)
    # the walkers cross the box many times (RMS path ≈ 7.7 nm in a 2 nm box)
    assert np.abs(x - wrapped).max() > 3 * box
    # unwrapping restores the continuous paths, starting from the first (wrapped) frame
    np.testing.assert_allclose(
        unwrap_positions(wrapped, [box] * 3), x - x[0] + wrapped[0], atol=1e-9
    )
    msd, vacf = msd_vacf_from_trajectory(wrapped, None, dt, 100, box=np.full(3, box))
    assert vacf is None
    d = diffusion_coefficient(msd)
    assert d.D == pytest.approx(d_true, abs=4 * d.D_error)
    assert d.D_error < 0.1 * d_true
    # the same arrays through the array-level fit
    m = diffusion_from_msd(msd.lag_time, msd.msd, msd_subsets=msd.subset_msd[0])
    assert m.D == pytest.approx(d.D, rel=1e-12)
    assert m.D_error == pytest.approx(d.D_error, rel=1e-12)
    # frames too far apart for the minimum image are flagged
    with pytest.warns(UserWarning, match="box edges between two frames"):
        unwrap_positions(wrapped[::400], [box] * 3)
    # without the box, the wrapped positions jump and the MSD is wrong
    wrong, _ = msd_vacf_from_trajectory(wrapped, None, dt, 100)
    assert diffusion_coefficient(wrong).D < 0.5 * d_true


def test_ballistic_motion_across_the_box_edge():
    dt, box, n_frames = 0.05, 3.0, 400
    rng = np.random.default_rng(2)
    v = rng.normal(0.0, 1.0, (20, 3))  # nm/ps, |v| dt < L/2
    t = np.arange(n_frames) * dt
    x = rng.random((20, 3)) * box + t[:, None, None] * v
    wrapped = np.mod(x, box)
    velocities = np.broadcast_to(v, (n_frames, 20, 3))
    boxes = np.full((n_frames, 3), box)  # per-frame box edges
    msd, vacf = msd_vacf_from_trajectory(wrapped, velocities, dt, 50, box=boxes)
    v2 = float((v * v).sum(axis=1).mean())
    np.testing.assert_allclose(msd.msd, v2 * msd.lag_time**2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(vacf.vacf, v2, rtol=1e-12)
    np.testing.assert_allclose(vacf.normalized, 1.0, rtol=1e-12)


def test_fft_correlators_match_the_engine_streaming_correlators():
    rng = np.random.default_rng(5)
    n_frames, n, n_lags, dt = 300, 30, 60, 0.1
    x = np.cumsum(rng.normal(0.0, 0.1, (n_frames, n, 3)), axis=0) + 5.0
    v = rng.normal(size=(n_frames, n, 3))
    types = np.arange(n) % 3
    msd, vacf = msd_vacf_from_trajectory(x, v, dt, n_lags - 1, types=types, chunk_bytes=4096)
    # every lag exactly (the FFT estimator's lags; the default is multiple-tau beyond 32)
    stream_msd = MeanSquaredDisplacement(n, n_lags, dt, types=types, linear_lags=None)
    stream_vacf = VelocityAutocorrelation(n, n_lags, dt, types=types, linear_lags=None)
    for k in range(n_frames):
        stream_msd.accumulate(x[k])
        stream_vacf.accumulate(v[k])
    a, b = stream_msd.result(), stream_vacf.result()
    for name in ("lag_time", "n_origins", "subset_size"):
        np.testing.assert_array_equal(getattr(msd, name), getattr(a, name))
    for name in ("msd", "msd_by_type", "subset_msd"):
        np.testing.assert_allclose(getattr(msd, name), getattr(a, name), rtol=1e-10, atol=1e-12)
    for name in ("vacf", "vacf_by_type", "subset_vacf", "normalized"):
        np.testing.assert_allclose(getattr(vacf, name), getattr(b, name), rtol=1e-9, atol=1e-12)
    assert diffusion_coefficient(msd).D == pytest.approx(diffusion_coefficient(a).D, rel=1e-9)
    assert green_kubo_diffusion(vacf).D == pytest.approx(
        green_kubo_diffusion(b).D, rel=1e-9, abs=1e-12
    )


def test_diffusion_from_msd_exact_line_and_error_methods():
    t = np.linspace(0.0, 10.0, 101)
    msd = 6.0 * 0.25 * t + 0.3
    m = diffusion_from_msd(t, msd, fit_range=(1.0, 8.0))
    assert m.D == pytest.approx(0.25, rel=1e-12)
    assert m.fit_range == pytest.approx((1.0, 8.0))
    assert m.error_method == "slope standard error"
    assert m.D_error == pytest.approx(0.0, abs=1e-12)
    # an MSD error that grows with t, fully correlated bound: δD ≤ Σ|c_k| σ_k / 6
    err = 0.01 * t
    bound = diffusion_from_msd(t, msd, err, fit_range=(1.0, 8.0))
    tm = t[(t >= 1.0 - 1e-9) & (t <= 8.0 + 1e-9)]
    c = (tm - tm.mean()) / ((tm - tm.mean()) ** 2).sum()
    assert bound.D_error == pytest.approx(float(np.abs(c) @ (0.01 * tm)) / 6.0, rel=1e-12)
    with pytest.raises(ValueError, match="at least 3"):
        diffusion_from_msd(t, msd, fit_range=(1.0, 1.1))


# ---- engine sweep ------------------------------------------------------------------------------

VARIANTS = [("vv", 0.01), ("vv", 0.05), ("vv", 0.09), ("shardlow", 0.05), ("vv", 0.6)]


@pytest.fixture(scope="module")
def sweep():
    model = gw_model()
    state = State.random(model, [192], 4.0, 1.0, 5)  # ρ = 3 in a 4 nm box
    state = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=1).run(state, 250).state
    state.step, state.time = 0, 0.0
    ref = json.loads(REFERENCE.read_text())["0.01"]  # LAMMPS, N = 24000
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)  # the sweep sets its own count
    result = engine_sweep(
        model,
        state,
        1.0,
        VARIANTS,
        40.0,
        seed=7,
        reference_rdf=(ref["rdf_r"], ref["rdf_g"], None),
        reference_diffusion=(0.29, 0.01),
        threads=1,
        equilibration_ps=1.0,
    )
    threads_after = numba.get_num_threads()
    numba.set_num_threads(1)
    return result, threads_after


def test_engine_sweep_rows_are_finite_and_vv_kT_error_grows_with_dt(sweep):
    result, threads_after = sweep
    assert threads_after == numba.config.NUMBA_NUM_THREADS  # restored after the sweep
    assert [(r["integrator"], r["dt"]) for r in result.rows] == VARIANTS
    ok = [r for r in result.rows if r["status"] == "ok"]
    assert len(ok) == 4
    for row in ok:
        assert set(row) == set(SWEEP_COLUMNS)
        for key in (
            "wall_s",
            "kT_mean",
            "kT_mean_err",
            "kT_error",
            "rdf_error",
            "rdf_error_err",
            "diffusion",
            "diffusion_err",
            "diffusion_rel_error",
            "pressure",
            "kT_configurational_err",
            "block_ps",
        ):
            assert math.isfinite(row[key]), (row["integrator"], row["dt"], key)
        # D's error is the dpd stage's: at least the particle-subset one, named
        assert row["diffusion_error_method"]
        assert math.isnan(row["vacf_error"])  # no reference VACF given
        assert row["simulated_ps"] == pytest.approx(40.0, rel=0.01)
        assert row["steps"] == round(40.0 / row["dt"])
        assert row["threads"] == 1
        # structure of the tiny fluid against LAMMPS: a few per cent at most
        assert row["rdf_error"] < 0.1
    vv = [r["kT_error"] for r in ok if r["integrator"] == "vv"]
    assert vv[0] < vv[1] < vv[2]
    assert vv[2] > 0.05  # Groot–Warren vv at Δt = 0.09 runs visibly hot
    # the runs behind the rows carry the curves for the figures
    run = result.runs[0]
    assert run.rdf is not None and run.msd is not None and run.thermo is not None


def test_engine_sweep_vacf_error_against_a_reference_curve(sweep):
    """Against the VACF of its own 0.01 run (same seed and start: the same trajectory), the
    0.01 row's VACF error is 0; the hot vv 0.09 run's is not, with a finite error from its
    time blocks."""
    result, _ = sweep
    model = gw_model()
    state = State.random(model, [192], 4.0, 1.0, 5)
    state = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=1).run(state, 250).state
    state.step, state.time = 0, 0.0
    vacf = result.runs[0].vacf
    again = engine_sweep(
        model,
        state,
        1.0,
        [("vv", 0.01), ("vv", 0.09)],
        40.0,
        seed=7,
        reference_vacf=(vacf.lag_time, vacf.vacf, None),
        threads=1,
        equilibration_ps=1.0,
    )
    same, hot = again.rows
    assert same["vacf_error"] == pytest.approx(0.0, abs=1e-12)
    assert hot["vacf_error"] > 0.01 and math.isfinite(hot["vacf_error_err"])
    assert hot["vacf_error_err"] > 0.0


def test_engine_sweep_blow_up_is_an_unstable_row(sweep):
    result, _ = sweep
    row = result.rows[-1]
    assert row["status"] == "unstable"
    assert "blew up" in row["message"]
    assert math.isnan(row["kT_error"]) and math.isnan(row["rdf_error"])
    assert result.runs[-1].status == "unstable" and result.runs[-1].rdf is None


def test_recommended_dt_of_the_sweep_rejects_the_hot_and_the_unstable_steps(sweep):
    """Groot–Warren vv runs > 5 % hot at Δt = 0.09 and blows up at 0.6: the rule keeps a step
    below both."""
    result, _ = sweep
    choice = recommend_dt(result.rows, "vv")
    assert choice.dt in (0.01, 0.05) and choice.reference_dt == 0.01
    checks = {c["dt"]: c for c in choice.checks}
    assert set(checks) == {0.01, 0.05, 0.09, 0.6}
    assert "kT" in checks[0.09]["failed"] and checks[0.6]["failed"] == ["unstable"]
    assert choice.rule == DT_RULE and "." in choice.reason
    assert choice.as_dict()["dt"] == choice.dt


def test_stepping_time_of_a_run_leaves_out_its_samplers():
    """The CG side of the speed-up: the engine's stepping time excludes the samplers' (here
    four samples of 50 ms of sleep)."""
    import time

    class Sleeper:
        interval = 25

        def sample(self, state):
            time.sleep(0.05)

    model = gw_model()
    state = State.random(model, [64], 2.5, 1.0, 3)
    engine = DPDEngine(model, integrator="shardlow", dt=0.02, kT=1.0, seed=1)
    engine.run(state, 2)  # compiled before the timed run
    run = engine.run(state, 100, samplers=[Sleeper()])
    assert 0.0 < run.stepping_wall_time <= run.wall_time - 0.2
    assert 0.0 < run.stepping_cpu_time


def _row(dt, kT_error=0.0, rdf=0.05, d=1.0, status="ok"):
    return {
        "integrator": "shardlow",
        "dt": dt,
        "status": status,
        "kT_error": kT_error,
        "kT_error_err": 0.002,
        "rdf_error": rdf,
        "rdf_error_err": 0.005,
        "diffusion": d,
        "diffusion_err": 0.02,
    }


def test_recommended_dt_is_the_largest_of_an_unbroken_run_of_passing_steps():
    rows = [_row(0.01), _row(0.02, 0.015), _row(0.04, rdf=0.075), _row(0.08)]
    choice = recommend_dt(rows, "shardlow")
    # 0.02: 1.5 % is within 1 % + 3 x 0.2 %; 0.04: RDF 0.075 > 0.05 + 3 x 0.0071 fails, and the
    # passing 0.08 above it is not taken
    assert choice.dt == 0.02
    assert [c["failed"] for c in choice.checks] == [[], [], ["rdf"], []]
    # at 2 σ (n_sigma) 1.5 % is too hot
    assert recommend_dt(rows, "shardlow", n_sigma=2.0).dt == 0.01
    # each step is compared with the pooled passing steps below it: a noisy smallest step alone
    # (D 1.0 ± 0.02) would fail 0.04 (D 1.09), the pooled 0.01 and 0.02 (1.04 ± 0.014) do not
    rows = [_row(0.01), _row(0.02, d=1.08), _row(0.04, d=1.09)]
    assert recommend_dt(rows, "shardlow").dt == 0.04
    rows = [_row(0.01), _row(0.02, d=1.1), _row(0.04, status="unstable")]
    choice = recommend_dt(rows, "shardlow")
    assert choice.dt == 0.01 and choice.checks[1]["failed"] == ["diffusion"]
    # the reference itself too hot: no choice, and the reason says what to do
    choice = recommend_dt([_row(0.01, 0.03), _row(0.02)], "shardlow")
    assert choice.dt is None and "sweep smaller time steps" in choice.reason
    with pytest.raises(ValueError, match="vv"):
        recommend_dt(rows, "vv")


def test_recommended_dt_checks_the_configurational_temperature_and_the_vacf():
    """A step whose kT_conf moved by more than 3 σ from the smallest step's, or whose VACF
    error grew beyond the smallest step's + 3 σ, fails; the choice names what stopped it."""

    def row(dt, conf=1.2, vacf=0.05):
        return {
            **_row(dt),
            "kT_configurational": conf,
            "kT_configurational_err": 0.01,
            "vacf_error": vacf,
            "vacf_error_err": 0.005,
        }

    # 0.02: 1.2 -> 1.24, 2.8 σ off (σ = 0.01 √2 = 0.0141, 3σ = 0.042): passes; 0.04 against the
    # pooled 0.01 and 0.02 (1.22 ± 0.0071): 1.27 is 4.1 σ off (σ = 0.0122), fails
    rows = [row(0.01), row(0.02, conf=1.24), row(0.04, conf=1.27)]
    choice = recommend_dt(rows, "shardlow")
    assert choice.dt == 0.02 and choice.stopped_by == ("kT_configurational",)
    assert "kT_configurational" in choice.reason
    # 0.07 within 0.05 + 3 x 0.0071; 0.085 above the pooled 0.06 + 3 x 0.0061
    rows = [row(0.01), row(0.02, vacf=0.07), row(0.04, vacf=0.085)]
    choice = recommend_dt(rows, "shardlow")
    assert choice.dt == 0.02 and choice.stopped_by == ("vacf",)
    assert choice.as_dict()["stopped_by"] == ["vacf"]
    # the largest swept step passes: nothing stopped the rule
    assert recommend_dt([row(0.01), row(0.02)], "shardlow").stopped_by == ()


# ---- figures and report ------------------------------------------------------------------------

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def pngs():
    r = np.linspace(0.01, 1.99, 100)
    g = model_rdf(r)
    t = np.linspace(0.0, 4.0, 81)
    rows = [
        {"integrator": "vv", "dt": 0.01, "wall_s": 0.3, "kT_error": 0.004, "kT_error_err": 0.002},
        {"integrator": "vv", "dt": 0.04, "wall_s": 0.08, "kT_error": 0.03, "kT_error_err": 0.003},
        {"integrator": "shardlow", "dt": 0.04, "wall_s": 0.1, "kT_error": 0.01},
        {"integrator": "vv", "dt": 0.6, "status": "unstable", "wall_s": 0.0, "kT_error": math.nan},
    ]
    gamma = 4.5 * (1 - r) ** 2 * (r < 1)
    gamma[::9] = np.nan  # bins without a plateau
    u = 12.5 * (1 - r) ** 2 * (r < 1)
    return {
        "rdf": figures.rdf_figure(
            ("MD", r, g, np.full_like(r, 0.01)),
            [("CG vv 0.01 ps", r, 1.01 * g, np.full_like(r, 0.02))],
            cutoff=1.0,
        ),
        "potentials": figures.potentials_figure(
            [("BI", r, u + 0.2), ("IBI", r, u, np.full_like(r, 0.1)), ("FM", r, 0.9 * u)],
            [("FM", r, 25.0 * (1 - r) * (r < 1))],
        ),
        "friction": figures.friction_figure(
            r,
            gamma,
            0.1 + 0 * r,
            0.5 * gamma,
            0.05 + 0 * r,
            fits=[("weight", r, 4.5 * (1 - r) ** 2)],
        ),
        "dynamics": figures.msd_vacf_figure(
            [("MD", t, 1.8 * t), ("CG", t, 1.7 * t)],
            [("MD", t, 3 * np.exp(-t / 0.3)), ("CG", t, 3 * np.exp(-t / 0.35))],
        ),
        "runtime": figures.error_vs_runtime_figure(
            figures.sweep_series(rows, "wall_s", "kT_error"),
            xlabel="CG wall time (s)",
            ylabel="|⟨k_BT⟩/k_BT − 1|",
            title="Thermostat error against run time",
        ),
    }


def test_figures_are_deterministic_png(pngs):
    for name, png in pngs.items():
        assert png.startswith(PNG), name
        assert len(png) > 5000, name
    r = np.linspace(0.01, 1.99, 50)
    again = figures.rdf_figure(("MD", r, model_rdf(r)), [])
    assert again == figures.rdf_figure(("MD", r, model_rdf(r)), [])
    series = figures.sweep_series(
        [{"integrator": "vv", "dt": 0.01, "wall_s": 1.0, "kT_error": 0.1, "status": "ok"}],
        "wall_s",
        "kT_error",
    )
    assert series[0].point_labels == ["dt=0.01 ps"] and series[0].error is None


def report_metrics() -> dict:
    return {
        "rdf_error": rdf_error(np.linspace(0.01, 1.99, 100), np.ones(100), np.ones(100), 1.0),
        "pressure_md": Metric(23.69, 0.05),
        "pressure_cg": {"value": 23.72, "error": 0.06},
        "diffusion_md": Metric(0.29, 0.01),
        "diffusion_cg": np.float64(0.28),
        "diffusion_rel_error": relative_error(0.28, 0.01, 0.29, 0.01),
        "vacf_error": Metric(0.12, math.nan),
        "speedup": speedup(3600.0, 100.0, 10.0, 1000.0),
        "timescale_separation": {"ratio": 0.8, "separated": False},
        "error_vs_runtime": {
            "engine_sweep": [{"integrator": "vv", "dt": 0.01, "kT_error": math.nan}],
            "md_length": [{"md_ps": 100.0, "rdf_error": 0.05}, {"md_ps": 400.0, "rdf_error": 0.02}],
        },
    }


def test_write_report_files(tmp_path, pngs):
    folder = tmp_path / "report"
    tables = [
        ReportTable(
            "Engine sweep",
            ["integrator", "dt", "kT_error"],
            [{"integrator": "vv", "dt": 0.01, "kT_error": math.nan}, ("vv", 0.04, 0.03)],
            "Thermostat error per integrator and time step.",
            headers=["integrator", "Δt (ps)", "kT error"],
        ),
        ReportTable("MD length", ["md_ps", "rdf_error"], [(100.0, 0.05), (400.0, 0.02)]),
    ]
    figs = [ReportFigure(name, png, f"The {name} figure.") for name, png in pngs.items()]
    notes = ["Poor time-scale separation: τ_F/τ_v = 0.8 > 0.3; the Markovian model is doubtful."]
    files = write_report(
        folder,
        "Groot–Warren fluid <validation>",
        report_metrics(),
        tables,
        figs,
        notes,
        {"seed": 7, "threads": 1, "inputs": {"md": "md/trajectory.h5md"}},
    )
    assert files.html.exists() and files.markdown.exists() and files.metrics.exists()
    assert not list(folder.glob(".*partial*"))  # atomic writes left no temporaries

    page = files.html.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert not re.search(r"(src|href)\s*=\s*[\"']?\s*(https?:)?//", page)
    assert "http://" not in page and "https://" not in page
    assert "url(" not in page and "@import" not in page and "<script" not in page
    assert "&lt;validation&gt;" in page  # text is escaped
    embedded = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert [base64.b64decode(e) for e in embedded] == list(pngs.values())
    assert "Poor time-scale separation" in page

    markdown = files.markdown.read_text()
    for path in files.figures:
        assert path.exists() and path.read_bytes().startswith(PNG)
        assert f"]({path.name})" in markdown
    assert "| integrator | Δt (ps) | kT error |" in markdown

    def no_nan(token):
        raise AssertionError(f"metrics.json holds {token}")

    summary = json.loads(files.metrics.read_text(), parse_constant=no_nan)
    metrics = summary["metrics"]
    assert set(REQUIRED_METRICS) <= set(metrics)
    assert metrics["pressure_md"] == {"value": 23.69, "error": 0.05}
    assert metrics["vacf_error"]["error"] is None  # NaN → null
    assert metrics["error_vs_runtime"]["engine_sweep"][0]["kT_error"] is None
    assert len(metrics["error_vs_runtime"]["md_length"]) == 2
    assert summary["units"]["diffusion_md"] == "nm2 ps-1"
    assert summary["notes"] == notes

    def numbers(obj):
        if isinstance(obj, dict):
            for v in obj.values():
                yield from numbers(v)
        elif isinstance(obj, list):
            for v in obj:
                yield from numbers(v)
        elif isinstance(obj, float):
            yield obj

    assert all(math.isfinite(x) for x in numbers(summary))


def test_write_report_refuses_missing_metric_keys(tmp_path):
    metrics = report_metrics()
    del metrics["pressure_cg"], metrics["speedup"], metrics["error_vs_runtime"]
    with pytest.raises(ValueError, match="pressure_cg, speedup, error_vs_runtime"):
        write_report(tmp_path / "r", "t", metrics)
    assert not (tmp_path / "r").exists()
    metrics = report_metrics()
    metrics["error_vs_runtime"] = [1, 2]
    with pytest.raises(ValueError, match="error_vs_runtime"):
        write_report(tmp_path / "r", "t", metrics)
    with pytest.raises(ValueError, match="not PNG"):
        write_report(tmp_path / "r", "t", report_metrics(), figures=[ReportFigure("x", b"GIF8")])
    assert not (tmp_path / "r").exists()


def test_the_state_point_is_the_md_measured_kT_after_nve():
    """After an NVE production every later stage works at the MD's measured k_BT (its kinetic
    temperature), the state point the data describe; a thermostatted (Nosé–Hoover) MD keeps the
    nominal one, which its measured mean only estimates; a summary without a usable temperature
    falls back to the nominal k_BT."""
    from mzdpd.pipeline.md_scene import state_point_kT
    from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

    summary = {"kT_measured": {"mean": 0.98, "error": 0.004}}
    assert state_point_kT(summary, "nve", 1.0) == (0.98, summary["kT_measured"])
    assert state_point_kT(summary, "nose_hoover", 1.0) == (1.0, summary["kT_measured"])
    old = {"temperature": {"mean": 118.6, "error": 0.3}}  # written before kT_measured existed
    kT, measured = state_point_kT(old, "nve", 120.27 * BOLTZMANN_KJ_PER_MOL_K)
    assert kT == pytest.approx(118.6 * BOLTZMANN_KJ_PER_MOL_K)
    assert measured["error"] == pytest.approx(0.3 * BOLTZMANN_KJ_PER_MOL_K)
    nan = {"temperature": {"mean": float("nan"), "error": float("nan")}}
    assert state_point_kT(nan, "nve", 1.0) == (1.0, None)


def test_student_t_factor_is_the_t_quantile():
    # computed from scipy.special (scipy.stats is slow to import): the same quantiles
    from scipy.stats import t

    from mzdpd.analysis.statistics import ONE_SIGMA, student_t_factor

    for n in (2, 3, 5, 11, 200):
        assert student_t_factor(n) == pytest.approx(t.ppf(0.5 * (1 + ONE_SIGMA), n - 1), rel=1e-12)
    assert student_t_factor(3) == pytest.approx(1.32, abs=0.005)
    assert math.isnan(student_t_factor(1))


def test_blocking_error_covers_the_spread_of_an_ar1_series():
    """An AR(1) series x_t = φ x_{t−1} + ε_t (φ = 0.95: correlation time ~20 samples) has the
    variance of its mean σ²/n · (1 + φ)/(1 − φ). The blocking error finds it (within its own
    scatter), and over independent series |mean| < error in about 68 % of them; the naive
    standard error σ/√n covers far less."""
    from mzdpd.analysis import blocking_average

    phi, n, sigma = 0.95, 4096, 1.0
    exact = sigma / math.sqrt(n) * math.sqrt((1 + phi) / (1 - phi))
    rng = np.random.default_rng(7)
    covered, naive_covered, errors = 0, 0, []
    trials = 150
    for _ in range(trials):
        eps = rng.normal(0.0, sigma * math.sqrt(1 - phi**2), n)
        x = np.empty(n)
        x[0] = rng.normal(0.0, sigma)
        for t in range(1, n):
            x[t] = phi * x[t - 1] + eps[t]
        b = blocking_average(x)
        assert b.plateau and b.block_size >= 16
        errors.append(b.standard_error)
        covered += abs(b.mean) < b.error
        naive_covered += abs(b.mean) < x.std(ddof=1) / math.sqrt(n)
    assert np.median(errors) == pytest.approx(exact, rel=0.2)
    assert 0.58 < covered / trials < 0.80
    assert naive_covered / trials < 0.35


def test_time_block_error_of_D_covers_collective_motion_the_subsets_miss():
    """Particles that share one random walk (collective motion, as all beads of a short MD
    share its time window) besides their own: D = D_common + D_own. The particle-subset error
    sees only the particles' own scatter and misses the common part; the scatter of D over
    independent time blocks covers the true D in about 68 % of independent trajectories."""
    from mzdpd.analysis import (
        diffusion_coefficient,
        diffusion_time_blocks,
        msd_vacf_from_trajectory,
    )

    dt, n_frames, n_particles = 0.1, 2400, 32
    d_common, d_own = 0.02, 0.02
    rng = np.random.default_rng(3)
    block_hits = subset_hits = 0
    trials = 40
    for _ in range(trials):
        common = np.cumsum(rng.normal(0, math.sqrt(2 * d_common * dt), (n_frames, 1, 3)), axis=0)
        own = np.cumsum(rng.normal(0, math.sqrt(2 * d_own * dt), (n_frames, n_particles, 3)), 0)
        x = common + own
        msd, _ = msd_vacf_from_trajectory(x, None, dt, 150)
        fit = diffusion_coefficient(msd)
        blocks = diffusion_time_blocks(x, dt, fit.fit_range)
        assert blocks.n_blocks == 8 and blocks.block_ps >= 2 * fit.fit_range[1]
        truth = d_common + d_own
        block_hits += abs(fit.D - truth) < max(blocks.error, fit.D_error)
        subset_hits += abs(fit.D - truth) < fit.D_error
    assert block_hits / trials > 0.55
    assert subset_hits / trials < 0.45


# ---- the diffusive window, the verdict, and a report without raw blobs --------------------------


def test_the_diffusive_window_check_tells_diffusive_from_ballistic_and_caged_msd():
    from mzdpd.analysis.diffusion import diffusive_window, local_msd_exponent

    # Langevin particle: MSD = 6 D (t − τ (1 − e^{−t/τ})), ballistic for t ≪ τ, diffusive for t ≫ τ
    tau, D = 0.5, 0.2
    t = np.linspace(0.0, 100.0, 2001)
    msd = 6.0 * D * (t - tau * (1.0 - np.exp(-t / tau)))
    alpha = local_msd_exponent(t, msd)
    assert np.isnan(alpha[0])  # t = 0 has no logarithm
    assert abs(alpha[1] - 2.0) < 0.1 and abs(alpha[-1] - 1.0) < 0.01  # α ≈ 2 − t/(3τ) early
    late = diffusive_window(t, msd, (20.0, 80.0))
    assert late.diffusive and abs(late.exponent - 1.0) < 0.05
    early = diffusive_window(t, msd, (0.05, 1.0))
    assert not early.diffusive and early.local_max > 1.5
    # a sub-diffusive (caged) MSD ∝ t^0.7 is refused and its exponent measured
    caged = diffusive_window(t, 0.3 * t**0.7, (20.0, 80.0))
    assert not caged.diffusive
    assert abs(caged.exponent - 0.7) < 1e-9 and abs(caged.local_min - 0.7) < 1e-6
    # the tolerance decides: 0.7 is within 0.35 of 1
    assert diffusive_window(t, 0.3 * t**0.7, (20.0, 80.0), tolerance=0.35).diffusive


def test_the_verdict_rule_passes_warns_and_fails_by_the_tolerances():
    from mzdpd.validation.verdict import classify, headline, merge_tolerances

    assert classify(0.04, 0.01, 0.05) == "pass"
    assert classify(0.08, 0.001, 0.05) == "warn"  # within warn_factor = 2 of the tolerance
    assert classify(0.3, 0.2, 0.05) == "warn"  # excess within 2 sigma: this run cannot tell
    assert classify(0.3, 0.01, 0.05) == "fail"
    assert classify(0.3, 0.01, 0.05, noise_floor=0.2) == "warn"  # the MD is too noisy
    assert classify(math.nan, 0.01, 0.05) == "n/a"
    with pytest.raises(ValueError, match=r"validate\.tolerances\.rdf: no such tolerance"):
        merge_tolerances({"rdf": 0.1})

    metrics = {
        "rdf_error": {"value": 0.03, "error": 0.004},
        "rdf_noise_floor": 0.01,
        "diffusion_md": 0.010,
        "diffusion_cg": 0.013,
        "diffusion_rel_error": 0.3,
        "uncertainties": {
            "diffusion_md": 0.0002,
            "diffusion_cg": 0.0003,
            "diffusion_rel_error": 0.04,
        },
        "pressure_md": {"value": 4.9, "error": 0.02},
        "pressure_cg": {"value": 1.1, "error": 0.01},
        "pressure_cg_conservative": {"value": 4.8, "error": 0.03},
        "speedup": 16.5,
    }
    rows = {r.key: r for r in headline(metrics)}
    assert rows["rdf"].status == "pass"
    assert rows["diffusion"].status == "fail"
    assert rows["diffusion"].error_sigma == 0.04  # from metrics.uncertainties
    assert math.isclose(rows["diffusion"].noise_floor, 0.02)  # σ(D_MD)/D_MD
    # the conservative CG pressure is compared, 4.8 against 4.9: 2 % off
    assert rows["pressure"].status == "pass" and "conservative" in rows["pressure"].comment
    assert math.isclose(rows["pressure"].error, 0.1 / 4.9)
    assert rows["vacf"].status == "n/a"
    assert rows["speedup"].status == "pass"
    looser = {r.key: r for r in headline(metrics, {"diffusion_rel_error": 0.35})}
    assert looser["diffusion"].status == "pass"
    assert {r.key: r for r in headline(metrics, {"speedup_min": 20})}["speedup"].status == ("warn")
    # a D that would pass is only a warning when an MSD is not diffusive over its fit window
    windows = {"diffusive_window": {"md": {"diffusive": False}, "cg": {"diffusive": True}}}
    subdiffusive = {
        r.key: r for r in headline({**metrics, **windows}, {"diffusion_rel_error": 0.35})
    }
    assert subdiffusive["diffusion"].status == "warn"
    assert "MD not diffusive" in subdiffusive["diffusion"].comment
    # no MD cost (a trajectory from elsewhere): no speed-up and neither of its costs
    parts = {"speedup_parts": {"cg_cpu_seconds_per_ps": 0.15}}
    unmeasured = {r.key: r for r in headline({**metrics, "speedup": None, **parts})}["speedup"]
    assert unmeasured.status == "n/a" and unmeasured.md == unmeasured.cg == "–"


class _TextOf:
    """The visible text of an HTML page, by the standard library's parser."""

    def __init__(self, page: str):
        from html.parser import HTMLParser

        chunks: list[str] = []

        class Parser(HTMLParser):
            def handle_data(self, data):
                chunks.append(data)

        Parser().feed(page)
        self.text = "\n".join(chunks)


def rich_metrics() -> dict:
    """Metrics with the keys other stages add (nested dicts, lists of rows, strings)."""
    metrics = {key: None for key in REQUIRED_METRICS}
    metrics.update(
        {
            "rdf_error": 0.062,
            "rdf_noise_floor": 0.04,
            "rdf_peak_md": {"r_nm": 3.1, "g": 1.45},
            "rdf_peak_cg": {"r_nm": 3.0, "g": 1.40},
            "diffusion_md": 0.0035,
            "diffusion_cg": 0.0034,
            "diffusion_rel_error": 0.025,
            "vacf_error": 0.098,
            "vacf_noise_floor": 0.01,
            "vacf_decay_time_md": 0.12,
            "vacf_decay_time_cg": 0.10,
            "pressure_md": 4.9,
            "pressure_cg": 1.15,
            "speedup": 16.5,
            "uncertainties": {"rdf_error": 0.0072, "diffusion_md": 0.00037, "pressure_md": 0.019},
            "timescale_separation": {"tau_force_ps": 0.039, "tau_velocity_ps": 0.19},
            "model_potential": {
                "value": "fm",
                "chosen_by": "best",
                "selection_runs": [{"potential": "bi", "rdf_error": 0.13, "rdf_error_err": 0.01}],
            },
            "coarse_graining": {
                "n_atoms": 800,
                "n_beads": 32,
                "bead_types": ["A"],
                "bead_masses_amu": [25.0],
                "mapping": "molecule",
                "box_nm": [9.8, 9.8, 9.8],
                "dt_cg_ps": 0.02,
                "friction": "green_kubo",
            },
            "diffusive_window": {
                "tolerance": 0.1,
                "md": {"fit_range": [8.0, 32.0], "diffusive": False, "local_min": 0.7},
            },
            "speedup_parts": {
                "definition": "MD stepping CPU s per ps over CG stepping CPU s per ps",
                "md_cpu_s_per_ps": 0.15,
                "cg_cpu_s_per_ps": 0.009,
                "projection": {"n_stars": 100000, "speedup": 40.0},
                "units": {"md_cpu_s_per_ps": "s/ps", "cg_cpu_s_per_ps": "s/ps"},
            },
            "recommended_dt": {
                "dt": 0.04,
                "rule": "the largest swept Δt within the noise of the smallest",
                "reason": "0.04 ps: the largest that passes",
                "checks": [
                    {"dt": 0.02, "passed": True, "failed": []},
                    {"dt": 0.08, "failed": ["kT"]},
                ],
                "units": {"dt": "ps"},
            },
            "dt_cg": 0.02,
            "dt_md": 0.005,
            "kT": 0.9905,
            "kT_nominal": 1.0,
            "kT_md_measured": {"mean": 0.9905, "error": 0.0011},
            "pressure_route": "ramp",
            "memory": {
                "n_modes": 2,
                "relaxation_times_ps": [0.01, 0.08],
                "markovian": {"rdf_error": 0.06, "diffusion_rel_error": 0.2},
                "memory": {
                    "rdf_error": {"value": 0.05, "error": 0.01},
                    "diffusion_rel_error": 0.05,
                },
            },
            "some_future_key": {"nested": [{"a": 1}, {"a": 2}], "list": [1.0, 2.0]},
            "error_vs_runtime": {"engine": [{"integrator": "vv", "dt": 0.01, "kT_error": 0.001}]},
            "variants": [
                {"potential": "fm", "friction": "memory", "rdf_error": 0.05, "rdf_error_err": 0.01},
                {"potential": "fm", "friction": "radial+transverse", "rdf_error": 0.06},
            ],
        }
    )
    return metrics


def test_the_report_opens_with_the_verdict_and_prints_no_raw_dict_or_list(tmp_path, pngs):
    from mzdpd.validation.report import rows_table

    metrics = rich_metrics()
    variants = rows_table(
        "Variants",
        metrics["variants"],
        [("potential", "potential"), ("friction", "friction"), ("rdf_error", "RDF error")],
    )
    files = write_report(
        tmp_path / "report",
        "star melt",
        metrics,
        [variants],
        [ReportFigure("rdf", pngs["rdf"], "g(r)")],
        ["a note"],
        {"stages": {"md": {"wall_s": 40.0, "cpu_s": 52.0}}, "seeds": [1, 2], "inputs": {"a": "b"}},
        tolerances={"rdf_error": 0.07},
    )
    page = files.html.read_text()
    text = _TextOf(page).text
    for blob in ("{'", '{"', "[{", "['", "{}", "[]"):
        assert blob not in text, blob
    # the verdict comes first: the section, then everything else
    assert page.index("Verdict") < page.index("Variants") < page.index("All metrics")
    assert page.index("a note") < page.index("Variants")
    assert "800 atoms → 32 beads" in text and 'mapping "molecule"' in text
    assert "Δt_CG = 0.02 ps" in text and "recommended Δt_CG = 0.04 ps" in text
    assert "Rule: the largest swept Δt within the noise of the smallest." in text
    assert "k_BT = 0.9905 kJ/mol (the MD's measured; nominal 1)" in text
    # the ± column is filled from metrics.uncertainties: 0.062 ± 0.0072, to the error's digits
    assert "0.0620 ± 0.0072" in text
    assert "MD stepping CPU s per ps over CG stepping CPU s per ps" in text
    assert "Memory model against its Markovian limit" in text
    # variants: one row per potential × friction, value ± error merged in one cell
    assert "0.050 ± 0.010" in text and "radial+transverse" in text
    # run info as stage | wall s | CPU s
    assert re.search(r"<th>stage</th><th>wall s</th><th>CPU s</th>", page)
    summary = json.loads(files.metrics.read_text())
    verdict = {row["key"]: row["status"] for row in summary["verdict"]}
    assert verdict["rdf"] == "pass"  # 0.062 within the given tolerance 0.07
    assert verdict["pressure"] == "fail" and verdict["speedup"] == "pass"
    assert summary["tolerances"]["rdf_error"] == 0.07
    markdown = files.markdown.read_text()
    assert markdown.index("## Verdict") < markdown.index("## Variants")


def test_a_report_of_minimal_metrics_marks_every_quantity_not_measured(tmp_path):
    metrics = {key: None for key in REQUIRED_METRICS}
    metrics["error_vs_runtime"] = {}
    files = write_report(tmp_path / "r", "minimal", metrics)
    summary = json.loads(files.metrics.read_text())
    assert [row["status"] for row in summary["verdict"]] == ["n/a"] * 5
    assert "<strong>5 n/a</strong>" in files.html.read_text()


def test_tolerances_are_a_validate_table_with_one_line_errors():
    import tomllib

    from mzdpd.config import ConfigError, parse_scene

    root = Path(__file__).resolve().parents[1]
    with open(root / "configs" / "star_melt_small.toml", "rb") as fh:
        data = tomllib.load(fh)
    scene = parse_scene(data, "star.toml")
    assert scene.validate_.tolerances.rdf_error == 0.05
    data["validate"]["tolerances"] = {"rdf_error": 0.1, "diffusion": 0.2}
    with pytest.raises(ConfigError) as info:
        parse_scene(data, "star.toml")
    assert str(info.value).startswith("star.toml: validate.tolerances.diffusion: unknown key")
    assert "\n" not in str(info.value)
    data["validate"]["tolerances"] = {"rdf_error": -0.1}
    with pytest.raises(ConfigError, match=r"validate.tolerances.rdf_error = -0.1: must be > 0"):
        parse_scene(data, "star.toml")


def test_dynamics_and_green_kubo_figures_are_png(pngs):
    t = np.linspace(0.0, 40.0, 801)
    c = 3.0 * np.exp(-t / 0.2) * np.cos(t / 0.3)
    vacf = figures.vacf_figure(("MD", t, c, 0.01 + 0 * t), [("CG", t, 0.9 * c)], t_window=0.4)
    tau = 0.5
    msd = 6.0 * 0.2 * (t - tau * (1.0 - np.exp(-t / tau)))
    msd_png = figures.msd_figure([("MD", t, msd, 0.01 * msd), ("CG", t, 1.1 * msd)], [(8, 32)])
    lag = np.linspace(0.0, 1.0, 21)
    r = np.linspace(1.5, 4.5, 10)
    running = 40.0 * (1.0 - np.exp(-lag[:, None] / 0.05)) * np.exp(-r[None, :] / 4.0)
    running[:, 0] = np.nan  # a bin without samples
    gk = figures.green_kubo_figure(
        lag,
        r,
        running,
        0.05 * running,
        np.where(r > 2.0, 0.2, np.nan),
        0.5 * running,
        None,
        np.full(r.size, 0.3),
        bead_force_acf=(lag, np.exp(-lag / 0.04)),
        bead_velocity_acf=(lag, np.exp(-lag / 0.2)),
    )
    for png in (vacf, msd_png, gk):
        assert png.startswith(PNG) and len(png) > 5000
    again = figures.msd_figure([("MD", t, msd, 0.01 * msd), ("CG", t, 1.1 * msd)], [(8, 32)])
    assert again == msd_png


def test_engine_sweep_figure_draws_the_rows_of_a_sweep():
    rows = [
        {"integrator": "vv", "dt": 0.01, "wall_s": 0.3, "kT_error": 0.004, "rdf_error": 0.05,
         "rdf_noise_floor": 0.04, "diffusion_rel_error": 0.1, "diffusion_rel_error_err": 0.05},
        {"integrator": "shardlow", "dt": 0.04, "wall_s": 0.1, "kT_error": 0.01, "rdf_error": 0.06,
         "rdf_noise_floor": 0.04, "diffusion_rel_error": 0.2},
        {"integrator": "vv", "dt": 0.6, "status": "unstable", "wall_s": 0.0},
    ]  # fmt: skip
    png = figures.engine_sweep_figure(rows)
    assert png.startswith(PNG) and png == figures.engine_sweep_figure(rows)


def test_a_rewritten_report_removes_only_its_own_old_figures(tmp_path, pngs):
    folder = tmp_path / "report"
    metrics = {key: None for key in REQUIRED_METRICS}
    metrics["error_vs_runtime"] = {}
    write_report(folder, "t", metrics, figures=[ReportFigure("old", pngs["rdf"])])
    (folder / "mine.png").write_bytes(pngs["rdf"])  # not the report's
    write_report(folder, "t", metrics, figures=[ReportFigure("new", pngs["rdf"])])
    assert not (folder / "old.png").exists()
    assert (folder / "new.png").is_file() and (folder / "mine.png").is_file()


def test_validation_says_when_the_md_is_too_short_for_D_or_P():
    """A D_MD of relative error above 5 % (too short for D), one above 2.5 % (too short for a
    5 % D claim at 2σ; both say how much longer and name a longer scene), one from fewer than 2
    time blocks, and an MD pressure whose blocking found no plateau each get a note; a precise
    D and P get none."""
    from mzdpd.analysis import DiffusionBlocks
    from mzdpd.pipeline.stages.validate import md_length_notes
    from mzdpd.validation.metrics import DiffusionMetric

    def md(value, error, n_blocks):
        blocks = DiffusionBlocks(np.full(n_blocks, value), 64.0, (8.0, 32.0), error, error)
        return {"D": DiffusionMetric(value, error, fit_range=(8.0, 32.0)), "D_blocks": blocks}

    good_p = {"pressure": {"mean": 4.8, "error": 0.02, "plateau": True, "n_blocks": 200}}
    assert md_length_notes(md(0.0035, 0.00008, 3), good_p) == []  # 2.3 %
    notes = md_length_notes(md(0.0035, 0.0006, 3), good_p, "configs/x_long.toml")
    assert len(notes) == 1 and "too short for D" in notes[0] and "17%" in notes[0]
    # (0.1714 / 0.025)^2 = 47.02: 48 times the MD, and the longer scene named
    assert "48 times this MD" in notes[0] and "configs/x_long.toml" in notes[0]
    notes = md_length_notes(md(0.0035, 0.00014, 3), good_p)  # 4.0 %: enough for D, not a claim
    assert len(notes) == 1 and "too short for a 5% D claim" in notes[0] and "3 times" in notes[0]
    notes = md_length_notes(md(0.0035, 0.00008, 1), good_p)
    assert len(notes) == 1 and "1 time block(s)" in notes[0]
    short_p = {"pressure": {"mean": 4.8, "error": 0.02, "plateau": False, "n_blocks": 4}}
    notes = md_length_notes(md(0.0035, 0.00008, 3), short_p)
    assert len(notes) == 1 and notes[0].startswith("P_MD") and "lower bound" in notes[0]


def test_validation_says_when_the_cg_run_is_too_short_for_D():
    """The CG counterpart: a D_CG from fewer than 2 time blocks, and a D_CG whose relative error
    is above 5 % and at least D_MD's (the CG run is the limit), each get a note; the D row of
    the verdict names each side's error method."""
    from mzdpd.pipeline.stages.validate import cg_length_notes, diffusion_error_note
    from mzdpd.validation.metrics import DiffusionMetric
    from mzdpd.validation.verdict import headline

    d_md = DiffusionMetric(0.0035, 0.0001, fit_range=(8.0, 32.0), error_method="time blocks")

    def cg(error, n_blocks, method="time blocks (6 of 64 ps, Student-t)"):
        blocks = {"n_blocks": n_blocks, "block_ps": 64.0, "D": [0.0034] * n_blocks}
        return {"D": 0.0034, "error": error, "error_method": method, "time_blocks": blocks}

    assert cg_length_notes(cg(0.0001, 6), d_md) == []
    notes = cg_length_notes(cg(0.0004, 6), d_md)
    assert len(notes) == 1 and "CG run is too short for D" in notes[0] and "12%" in notes[0]
    notes = cg_length_notes(cg(0.0001, 1, "particle subsets"), d_md)
    assert len(notes) == 1 and "1 complete time block(s)" in notes[0]
    # the MD is the limit: its own note says so, not the CG's
    noisy_md = DiffusionMetric(0.0035, 0.0007, fit_range=(8.0, 32.0))
    assert cg_length_notes(cg(0.0004, 6), noisy_md) == []
    assert "CG time blocks (6 of 64 ps" in diffusion_error_note(d_md, cg(0.0001, 6))
    metrics = {
        "diffusion_md": {"value": 0.0035, "error": 0.0001, "error_method": "time blocks (3)"},
        "diffusion_cg": {"value": 0.0034, "error": 0.0002, "error_method": "particle subsets"},
        "diffusion_rel_error": {"value": 0.03, "error": 0.06},
    }
    row = {r.key: r for r in headline(metrics)}["diffusion"]
    assert "errors: MD time blocks (3), CG particle subsets" in row.comment
    # the report stage's flattened metrics carry the methods beside the values
    flat = {
        "diffusion_md": 0.0035,
        "diffusion_cg": 0.0034,
        "diffusion_md_error_method": "time blocks (3)",
        "diffusion_cg_error_method": "time blocks (6)",
        "diffusion_rel_error": 0.03,
    }
    row = {r.key: r for r in headline(flat)}["diffusion"]
    assert "errors: MD time blocks (3), CG time blocks (6)" in row.comment


def test_cg_thermo_errors_cover_a_slowly_correlated_series():
    """An AR(1) series of integrated correlation time ~130 samples (as the pressure of a small
    CG box, correlated over tens of ps): 10 fixed blocks of a 1000-sample run understate the
    scatter of the mean over independent runs; the larger of that and the time blocks' error
    (blocks of 160 samples, Student-t) describes it."""
    from scipy.signal import lfilter

    from mzdpd.analysis import block_average
    from mzdpd.pipeline.dpd_scene import thermo_average

    rng = np.random.default_rng(3)
    rho, n, runs = 0.985, 1000, 400
    x = lfilter([1.0], [1.0, -rho], rng.normal(size=(runs, n + 500)), axis=1)[:, 500:]
    t = np.arange(n) * 0.4  # ps
    scatter = x.mean(axis=1).std(ddof=1)
    stated = [thermo_average(s, t, 64.0) for s in x]
    rms = math.sqrt(np.mean([s["error"] ** 2 for s in stated]))
    rms_fixed = math.sqrt(np.mean([block_average(s)[1] ** 2 for s in x]))
    assert 0.85 < scatter / rms < 1.2
    assert scatter / rms_fixed > 1.25
    assert any(s["error_method"].startswith("time blocks (6 of 64 ps") for s in stated)
    # without time blocks (no MSD), or blocks that do not fit twice: the 10 fixed blocks
    assert thermo_average(x[0], t, None)["error_method"] == "10 blocks"
    assert thermo_average(x[0], t, 300.0)["error_method"] == "10 blocks"


def test_cg_vacf_time_block_error_covers_independent_runs():
    """Ornstein–Uhlenbeck velocities: the per-lag error of a streamed VACF from its time blocks
    matches the scatter of the VACF over independent runs."""
    from mzdpd.pipeline.dpd_scene import vacf_time_block_error

    n, n_frames, dt, gamma = 20, 3000, 0.05, 2.0
    decay = math.exp(-gamma * dt)
    curves, errors = [], []
    for seed in range(10):
        rng = np.random.default_rng(300 + seed)
        vacf = VelocityAutocorrelation(n, 40, dt)
        v = rng.normal(size=(n, 3))
        for _ in range(n_frames):
            vacf.accumulate(v)
            v = decay * v + math.sqrt(1 - decay**2) * rng.normal(size=(n, 3))
        res = vacf.result()
        curves.append(res.vacf)
        errors.append(vacf_time_block_error(res))
    scatter = np.std(curves, axis=0, ddof=1)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    ratio = scatter[:20].mean() / rms[:20].mean()
    assert 0.7 < ratio < 1.3


def test_md_time_blocks_cover_the_whole_trajectory():
    """D_MD's time blocks (md_time_block_factor with diffusion_time_blocks) cover the whole
    MD: a short run keeps blocks of twice the fit's largest lag, a long one 8 longer blocks
    that end at its last frames (not 8 of the short ones from its first quarter, whose scatter
    would be the error of a quarter of the run)."""
    from mzdpd.analysis import diffusion_time_blocks
    from mzdpd.pipeline.stages.common import MD_TIME_BLOCKS, md_time_block_factor

    assert md_time_block_factor(20_000, 0.01, 32.0) == 2.0  # 200 ps: 3 blocks of 64 ps
    rng = np.random.default_rng(5)
    dt, t_max = 0.5, 8.0
    for n_frames in (70, 1_000, 4_001):
        x = np.cumsum(rng.normal(0.0, 0.1, (n_frames, 4, 3)), axis=0)
        factor = md_time_block_factor(n_frames, dt, t_max)
        blocks = diffusion_time_blocks(
            x, dt, (2.0, t_max), max_blocks=MD_TIME_BLOCKS, block_factor=factor
        )
        block_frames = round(blocks.block_ps / dt)
        assert factor >= 2.0 and block_frames >= 2 * t_max / dt
        if n_frames * dt >= MD_TIME_BLOCKS * 2 * t_max + 2 * dt:
            assert blocks.n_blocks == MD_TIME_BLOCKS
            assert n_frames - MD_TIME_BLOCKS * block_frames < MD_TIME_BLOCKS + 3

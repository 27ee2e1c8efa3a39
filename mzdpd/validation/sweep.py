"""Error against run time of the CG engine (docs/design.md §7): one run per (integrator, Δt).

:func:`engine_sweep` runs :class:`~mzdpd.dpd.engine.DPDEngine` on the same model and starting
state for each variant, over the same simulated time, and measures each run against the
reference (the MD target, or the smallest-Δt run):

* the thermostat error |⟨k_BT⟩/k_BT − 1| (the integrator's time-step bias of the kinetic
  temperature), with ⟨k_BT⟩ a block average over the thermo records;
* the structural error :func:`~mzdpd.validation.metrics.rdf_error` against ``reference_rdf``;
* the configurational temperature and the pressure, their errors the larger of 10 fixed blocks
  and the scatter of time blocks as long as D's (Student-t), as the ``dpd`` stage states them;
* the diffusion coefficient from the MSD (Einstein fit over the same lag-time window for every
  variant), its error the larger of the time-block (Student-t) and particle-subset errors (the
  ``dpd`` stage's D error, which covers a second run), and |D/D_ref − 1| against
  ``reference_diffusion``;
* the VACF error :func:`~mzdpd.validation.metrics.vacf_error` against ``reference_vacf`` (the
  CG curve's error from its time blocks), its error the larger of the propagated one and the
  scatter of the time blocks' own VACF errors (Student-t);
* the engine wall time (s) of the production, the observables sampled in its compiled loop.

A run that blows up (:class:`~mzdpd.dpd.engine.SimulationBlowUp`) gives a row with
``status = "unstable"`` and the engine's message, not an exception.

:func:`recommend_dt` reads the rows of one integrator and picks the largest (so the cheapest:
the cost per simulated ps goes as 1/Δt) time step whose errors stay within the noise
(:data:`DT_RULE`): the kinetic and configurational temperatures and the RDF catch a step too
large for the conservative forces, D and the VACF a poorly integrated friction; the choice says
which check stopped it. ``dpd.dt = "auto"`` runs the dpd stage at it.

Units: Δt and times ps, k_BT kJ/mol, pressure kJ mol⁻¹ nm⁻³, D nm²/ps, wall time s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from mzdpd.analysis import (
    CorrelationSampler,
    MeanSquaredDisplacement,
    MSDResult,
    RadialDistribution,
    RDFResult,
    RDFSampler,
    VACFResult,
    VelocityAutocorrelation,
    block_average,
    block_error,
    diffusion_with_time_blocks,
    student_t_factor,
)
from mzdpd.dpd.engine import INTEGRATORS, DPDEngine, SimulationBlowUp, State, ThermoSeries
from mzdpd.model.cgmodel import CGModel
from mzdpd.validation.metrics import rdf_error, relative_error, vacf_error

__all__ = [
    "DT_CRITERIA",
    "DT_RULE",
    "SWEEP_COLUMNS",
    "SweepResult",
    "SweepRun",
    "TimeStepChoice",
    "engine_sweep",
    "recommend_dt",
]

#: Keys of every row, in table order. ``<name>_err`` is the standard error of ``<name>``.
SWEEP_COLUMNS = (
    "integrator",
    "dt",
    "status",
    "steps",
    "simulated_ps",
    "wall_s",
    "sampling_s",
    "threads",
    "kT_mean",
    "kT_mean_err",
    "kT_error",
    "kT_error_err",
    "kT_configurational",
    "kT_configurational_err",
    "pressure",
    "pressure_err",
    "pressure_conservative",
    "pressure_conservative_err",
    "rdf_error",
    "rdf_error_err",
    "rdf_noise_floor",
    "diffusion",
    "diffusion_err",
    "diffusion_rel_error",
    "diffusion_rel_error_err",
    "diffusion_error_method",
    "vacf_error",
    "vacf_error_err",
    "block_ps",
    "message",
)

#: Units of the row entries that have one.
SWEEP_UNITS = {
    "dt": "ps",
    "simulated_ps": "ps",
    "wall_s": "s",
    "sampling_s": "s",
    "kT_mean": "kJ/mol",
    "kT_mean_err": "kJ/mol",
    "kT_configurational": "kJ/mol",
    "kT_configurational_err": "kJ/mol",
    "pressure": "kJ/mol/nm^3",
    "pressure_err": "kJ/mol/nm^3",
    "pressure_conservative": "kJ/mol/nm^3",
    "pressure_conservative_err": "kJ/mol/nm^3",
    "diffusion": "nm^2/ps",
    "diffusion_err": "nm^2/ps",
    "block_ps": "ps",
}


@dataclass(frozen=True, eq=False)
class SweepRun:
    """The curves behind one row: the RDF (None without a reference RDF), the MSD, the VACF and
    the thermo series of the production run (all None for an unstable run)."""

    integrator: str
    dt: float
    status: str
    rdf: RDFResult | None
    msd: MSDResult | None
    thermo: ThermoSeries | None
    vacf: VACFResult | None = None


@dataclass(frozen=True, eq=False)
class SweepResult:
    """What :func:`engine_sweep` returns: one row per variant (a dict with the keys
    :data:`SWEEP_COLUMNS`, floats NaN where not measured), in the order of the variants, and the
    runs behind them (for figures)."""

    rows: list[dict[str, Any]]
    runs: list[SweepRun]
    columns: tuple[str, ...] = SWEEP_COLUMNS
    units: dict[str, str] | None = None


def _time_block_average(
    series: np.ndarray, times: np.ndarray, block_ps: float | None
) -> tuple[float, float]:
    """Mean of a thermo series and its error: the larger of 10 fixed blocks
    (:func:`~mzdpd.analysis.block_average`) and, given ``block_ps``, the scatter of the means of
    contiguous blocks of ``block_ps`` (at least 2) times the Student-t factor of their number (the
    ``dpd`` stage's thermo error: a small CG box's pressure stays correlated for tens of ps)."""
    mean, err = block_average(series)
    x = np.asarray(series, dtype=np.float64)
    if block_ps and x.size >= 4 and np.size(times) == x.size:
        per_block = round(block_ps / float(times[1] - times[0]))
        n_blocks = x.size // per_block if per_block >= 1 else 0
        if n_blocks >= 2:
            means = x[: n_blocks * per_block].reshape(n_blocks, per_block).mean(axis=1)
            t_err = float(means.std(ddof=1) / math.sqrt(n_blocks)) * student_t_factor(n_blocks)
            if not math.isfinite(err) or t_err > err:
                err = t_err
    return mean, err


def _vacf_curve_error(vacf: VACFResult) -> np.ndarray | None:
    """Standard error per lag of a streamed VACF (nm²/ps²) from its complete time blocks, times
    the Student-t factor of their number; None with fewer than 2 blocks."""
    origins = np.asarray(vacf.time_block_n_origins)
    complete = origins[:, 0] >= vacf.time_block_frames
    n = int(complete.sum())
    if n < 2:
        return None
    return block_error(np.asarray(vacf.time_block_vacf)[complete]) * student_t_factor(n)


def _steps(duration_ps: float, dt: float) -> int:
    return max(1, round(duration_ps / dt))


def _vacf_metric(vacf: VACFResult, ref: tuple) -> tuple[Any, float]:
    """The VACF error of a sweep run against the MD's (t, C, C_err), as the validation measures
    the ``dpd`` stage's (the CG curve interpolated onto the MD's lags): a step long against the
    VACF's decay samples the decay too coarsely to follow it, and the check says so (the CG
    curve's own lags would not: on a coarser grid the discrete L1 distance shrinks with the
    step, a check that cannot fail). Its error is the larger of the propagated one
    (:func:`~mzdpd.validation.metrics.vacf_error`, lags taken as independent) and the scatter
    of the run's complete time blocks' own VACF errors over the same window (std/√n times the
    Student-t factor of n): a block's curve moves as a whole, so the propagation alone
    undercounts what a second run sees."""
    t_cg = np.asarray(vacf.lag_time, dtype=np.float64)
    c_cg = np.asarray(vacf.vacf, dtype=np.float64)
    t_md, c_md, c_md_err = ref
    c_err = _vacf_curve_error(vacf)
    metric = vacf_error(t_md, c_cg, c_md, t_cg=t_cg, c_cg_err=c_err, c_md_err=c_md_err)
    origins = np.asarray(vacf.time_block_n_origins)
    complete = origins[:, 0] >= vacf.time_block_frames
    complete &= np.all(origins[:, t_cg <= metric.t_max + 1e-9] > 0, axis=1)
    scatter = math.nan
    if complete.sum() >= 2:
        values = [
            vacf_error(t_md, curve, c_md, metric.t_max, t_cg=t_cg).value
            for curve in np.asarray(vacf.time_block_vacf)[complete]
        ]
        n = len(values)
        scatter = float(np.std(values, ddof=1) / math.sqrt(n)) * student_t_factor(n)
    errors = [e for e in (metric.error, scatter) if math.isfinite(e)]
    return metric, max(errors) if errors else math.nan


def _reference_rdf(
    reference_rdf: tuple[Any, Any, Any] | None, n_types: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """(r, g (n_types, n_types, n), g_err or None) from a 1-d or per-type-pair reference."""
    if reference_rdf is None:
        return None
    if len(reference_rdf) != 3:
        raise ValueError("reference_rdf must be (r, g, g_err); g_err may be None")
    r = np.asarray(reference_rdf[0], dtype=np.float64)
    g = np.asarray(reference_rdf[1], dtype=np.float64)
    err = None if reference_rdf[2] is None else np.asarray(reference_rdf[2], dtype=np.float64)
    if r.ndim != 1 or r.size < 3 or not np.all(np.diff(r) > 0.0):
        raise ValueError("reference_rdf r must be an increasing 1-d grid of at least 3 points")
    if g.ndim == 1:
        if n_types != 1:
            raise ValueError(
                f"the model has {n_types} bead types: give the reference g as "
                f"({n_types}, {n_types}, {r.size}), one curve per type pair"
            )
        g = g[None, None, :]
        err = None if err is None else err[None, None, :]
    if g.shape != (n_types, n_types, r.size):
        raise ValueError(f"reference g has shape {g.shape}, need ({n_types}, {n_types}, {r.size})")
    if err is not None and err.shape != g.shape:
        raise ValueError(f"reference g_err has shape {err.shape}, g {g.shape}")
    return r, g, err


def _combined_rdf_error(
    ref: tuple[np.ndarray, np.ndarray, np.ndarray | None], res: RDFResult, r_max: float
) -> tuple[float, float, float]:
    """Mean over the type pairs a ≤ b of ε_ab, its error and noise floor."""
    r, g, err = ref
    n_types = g.shape[0]
    values, errors, floors = [], [], []
    for a in range(n_types):
        for b in range(a, n_types):
            m = rdf_error(
                r,
                res.g[a, b],
                g[a, b],
                r_max,
                g_cg_err=res.g_error[a, b] if res.n_blocks else None,
                g_md_err=None if err is None else err[a, b],
                r_cg=res.r,
            )
            values.append(m.value)
            errors.append(m.error)
            floors.append(m.noise_floor)
    n = len(values)
    value = float(np.mean(values))
    error = float(np.sqrt(np.sum(np.square(errors)))) / n
    floor = float(np.mean(floors))
    return value, error, floor


def _row(integrator: str, dt: float, steps: int, threads: int) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(SWEEP_COLUMNS, math.nan)
    row.update(
        integrator=integrator,
        dt=float(dt),
        status="ok",
        steps=int(steps),
        simulated_ps=steps * float(dt),
        threads=int(threads),
        message="",
    )
    return row


def engine_sweep(
    model: CGModel,
    state: State,
    kT: float,
    variants: Sequence[tuple[str, float]],
    duration_ps: float,
    *,
    seed: int,
    reference_rdf: tuple[Any, Any, Any] | None = None,
    reference_diffusion: tuple[float, float | None] | None = None,
    reference_vacf: tuple[Any, Any, Any] | None = None,
    threads: int | None = None,
    equilibration_ps: float = 0.0,
    thermo_interval_ps: float = 0.1,
    rdf_interval_ps: float = 0.5,
    rdf_r_max: float | None = None,
    correlation_interval_ps: float = 0.1,
    max_lag_ps: float | None = None,
    fit_range: tuple[float, float] | None = None,
    lambda_: float = 0.5,
    table_points: int = 2001,
    conservative_substeps: int = 1,
    max_temperature_ratio: float = 10.0,
    progress: bool = False,
) -> SweepResult:
    """Run the engine once per ``(integrator, dt)`` variant and measure each run's errors.

    Every variant starts from ``state`` (equilibrated by the caller, or by ``equilibration_ps``
    of the variant itself, discarded; forces the state carries are dropped, as they belong to
    the integrator and time step that made it), runs ``round(duration_ps / dt)`` steps with
    the pair-noise ``seed``, and samples at fixed *physical* intervals (each rounded to a whole
    number of steps, at least one), so all variants are measured alike:

    * thermo every ``thermo_interval_ps``: ⟨k_BT⟩ ± block error (10 blocks, start record
      dropped), ``kT_error`` = |⟨k_BT⟩ / kT − 1| (dimensionless), the configurational
      temperature and the virial pressure (kJ mol⁻¹ nm⁻³);
    * with ``reference_rdf = (r, g, g_err)`` (nm, g 1-d for one bead type or (n_types, n_types,
      n) per type pair; g_err may be None): g(r) every ``rdf_interval_ps`` on bins matching the
      reference grid (bin centres ``r``, up to half the box), and ``rdf_error`` =
      ∫₀^{r_max}|g − g_ref| dr / ∫₀^{r_max} g_ref dr (mean over type pairs), r_max =
      ``rdf_r_max`` or the model's largest cutoff (capped by the grids);
    * the MSD every ``correlation_interval_ps`` over lags up to ``max_lag_ps`` (default a
      quarter of the run), D (nm²/ps) from the Einstein fit over ``fit_range`` (ps; default 20%
      to 80% of ``max_lag_ps``, the same window for every variant), its error the larger of
      the time-block (contiguous blocks of twice the fit's largest lag, Student-t) and the
      particle-subset errors (``diffusion_error_method`` says which), and with
      ``reference_diffusion = (D, dD)`` the error |D / D_ref − 1|; the time blocks' length is
      ``block_ps``, which also bounds the thermo errors from below (:func:`_time_block_average`);
    * the VACF on the MSD's lags, and with ``reference_vacf = (t, C, C_err)`` (ps, nm²/ps²;
      C_err may be None) the :func:`~mzdpd.validation.metrics.vacf_error` against it, the CG
      curve's error from its time blocks.

    The observables are sampled inside the engine's compiled loop. ``wall_s`` is the engine's
    stepping time of the production (the in-loop sampling included; ``sampling_s`` is what the
    Python side spent beyond it); each engine first takes two untimed steps so that JIT
    compilation is not timed. ``threads`` sets the numba thread count for the sweep (restored
    afterwards); the default keeps the current one. CPU seconds are ``wall_s × threads``.

    Returns a :class:`SweepResult`: ``rows`` (dicts keyed by :data:`SWEEP_COLUMNS`) and ``runs``
    (the curves). A variant that blows up has ``status = "unstable"``, in ``message`` the phase
    (``warm-up``, ``equilibration``, ``production``) and the engine's message, in ``steps`` and
    ``simulated_ps`` the production steps completed before it, and NaN metrics; ``steps`` of a
    stable run is the number of production steps (``simulated_ps = steps · dt``, which may
    differ slightly from ``duration_ps``).
    """
    kT = float(kT)
    if not (math.isfinite(kT) and kT > 0.0):
        raise ValueError(f"kT = {kT} kJ/mol: the sweep needs a heat bath, kT > 0")
    duration_ps = float(duration_ps)
    if not (math.isfinite(duration_ps) and duration_ps > 0.0):
        raise ValueError(f"duration_ps = {duration_ps}: must be positive")
    if not variants:
        raise ValueError("variants is empty: give at least one (integrator, dt)")
    for integrator, dt in variants:
        if integrator not in INTEGRATORS:
            raise ValueError(f"variant ({integrator!r}, {dt}): integrator must be in {INTEGRATORS}")
        if not (math.isfinite(float(dt)) and float(dt) > 0.0):
            raise ValueError(f"variant ({integrator!r}, {dt}): dt must be positive (ps)")
    for name, value in (
        ("thermo_interval_ps", thermo_interval_ps),
        ("rdf_interval_ps", rdf_interval_ps),
        ("correlation_interval_ps", correlation_interval_ps),
    ):
        if not (math.isfinite(float(value)) and float(value) > 0.0):
            raise ValueError(f"{name} = {value}: must be positive (ps)")
    n_types = len(model.bead_types)
    ref_rdf = _reference_rdf(reference_rdf, n_types)
    ref_vacf = None
    if reference_vacf is not None:
        if len(reference_vacf) != 3:
            raise ValueError("reference_vacf must be (t, C, C_err); C_err may be None")
        t_ref, c_ref = (np.asarray(x, dtype=np.float64).reshape(-1) for x in reference_vacf[:2])
        c_ref_err = reference_vacf[2]
        if c_ref_err is not None:
            c_ref_err = np.asarray(c_ref_err, dtype=np.float64).reshape(-1)
        ref_vacf = (t_ref, c_ref, c_ref_err)
    lag_ps = 0.25 * duration_ps if max_lag_ps is None else float(max_lag_ps)
    window = (0.2 * lag_ps, 0.8 * lag_ps) if fit_range is None else tuple(map(float, fit_range))

    hist_r_max = n_bins = r_max = None
    if ref_rdf is not None:
        r_ref = ref_rdf[0]
        dr = float(r_ref[1] - r_ref[0])
        hist_r_max = min(float(r_ref[-1]) + 0.5 * dr, 0.5 * float(state.box.min()) * (1 - 1e-9))
        n_bins = max(2, math.floor(hist_r_max / dr + 1e-9))
        hist_r_max = n_bins * dr
        last_centre = hist_r_max - 0.5 * dr
        r_max = model.max_cutoff if rdf_r_max is None else float(rdf_r_max)
        r_max = min(r_max, float(r_ref[-1]), last_centre)

    previous_threads = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    used_threads = numba.get_num_threads()
    rows: list[dict[str, Any]] = []
    runs: list[SweepRun] = []
    try:
        for integrator, dt in variants:
            dt = float(dt)
            steps = _steps(duration_ps, dt)
            row = _row(integrator, dt, steps, used_threads)
            engine = DPDEngine(
                model,
                integrator=integrator,
                dt=dt,
                kT=kT,
                seed=seed,
                lambda_=lambda_,
                table_points=table_points,
                max_temperature_ratio=max_temperature_ratio,
                conservative_substeps=conservative_substeps if integrator != "vv" else 1,
            )
            rdf = None
            if ref_rdf is not None:
                rdf = RadialDistribution(n_types, hist_r_max, n_bins)
            corr_every = _steps(correlation_interval_ps, dt)
            sample_dt = corr_every * dt
            n_lags = math.floor(lag_ps / sample_dt + 1e-9) + 1
            n_lags = max(n_lags, 2)
            msd = MeanSquaredDisplacement(state.n_particles, n_lags, sample_dt, types=state.types)
            vacf = VelocityAutocorrelation(state.n_particles, n_lags, sample_dt, types=state.types)
            samplers: list[Any] = [CorrelationSampler(msd, vacf, corr_every)]
            if rdf is not None:
                samplers.append(RDFSampler(rdf, _steps(rdf_interval_ps, dt)))
            # the forces a state carries belong to the integrator and Δt that made it
            start = state.copy()
            start.forces = None
            production = None
            started = None
            wall = sampling = 0.0
            phase = "warm-up"
            try:
                engine.run(start, 2, thermo_interval=1)  # JIT warm-up, untimed
                if equilibration_ps > 0.0:
                    phase = "equilibration"
                    equilibrated = engine.run(
                        start,
                        _steps(equilibration_ps, dt),
                        thermo_interval=_steps(thermo_interval_ps, dt),
                        progress=progress,
                        description=f"equilibrate {integrator} dt={dt:g}",
                    )
                    start = equilibrated.state
                    start.step, start.time = 0, 0.0
                phase = "production"
                started = time.perf_counter()
                production = engine.run(
                    start,
                    steps,
                    thermo_interval=_steps(thermo_interval_ps, dt),
                    samplers=samplers,
                    progress=progress,
                    description=f"{integrator} dt={dt:g}",
                )
                wall = production.stepping_wall_time
                sampling = production.wall_time - production.stepping_wall_time
            except SimulationBlowUp as exc:
                wall = 0.0 if started is None else time.perf_counter() - started
                completed = max(int(exc.step) - start.step - 1, 0) if started is not None else 0
                row.update(
                    status="unstable",
                    message=f"{phase}: {exc}",
                    steps=completed,
                    simulated_ps=completed * dt,
                )
            row["wall_s"] = max(wall, 0.0)
            row["sampling_s"] = max(sampling, 0.0)
            if production is None:
                rows.append(row)
                runs.append(SweepRun(integrator, dt, "unstable", None, None, None))
                continue
            th = production.thermo
            records = slice(1, None) if th.step.size > 1 else slice(None)
            # the time blocks of the MSD (twice the D fit's largest lag) bound the thermo errors
            block_ps = msd.time_block_frames * msd.sample_dt if msd.n_frames else None
            row["block_ps"] = math.nan if block_ps is None else float(block_ps)
            times = np.asarray(th.time)[records]

            def average(series, records=records, times=times, block_ps=block_ps):
                return _time_block_average(series[records], times, block_ps)

            kT_mean, kT_mean_err = average(th.kT_kinetic)
            row["kT_mean"], row["kT_mean_err"] = kT_mean, kT_mean_err
            kT_err = relative_error(kT_mean, kT_mean_err, kT, 0.0)
            row["kT_error"], row["kT_error_err"] = kT_err.value, kT_err.error
            conf, conf_err = average(th.kT_configurational)
            row["kT_configurational"], row["kT_configurational_err"] = conf, conf_err
            pressure, pressure_err = average(th.pressure)
            row["pressure"], row["pressure_err"] = pressure, pressure_err
            p_cons, p_cons_err = average(th.pressure_conservative)
            row["pressure_conservative"], row["pressure_conservative_err"] = p_cons, p_cons_err

            rdf_res = None
            if rdf is not None and rdf.n_frames:
                rdf_res = rdf.result(n_blocks=5)
                value, error, floor = _combined_rdf_error(ref_rdf, rdf_res, r_max)
                row["rdf_error"], row["rdf_error_err"], row["rdf_noise_floor"] = (
                    value,
                    error,
                    floor,
                )
            msd_res = msd.result() if msd.n_frames >= 3 else None
            if msd_res is not None:
                try:
                    d, blocks = diffusion_with_time_blocks(msd_res, window)
                except ValueError as exc:
                    row["message"] = f"no diffusion coefficient: {exc}"
                else:
                    row["diffusion"], row["diffusion_err"] = d.D, d.D_error
                    row["diffusion_error_method"] = d.error_method
                    if blocks.n_blocks < 2:
                        # the subsets miss the slow collective noise a second run sees
                        row["diffusion_error_method"] += (
                            f" (only {blocks.n_blocks} time block of {blocks.block_ps:.3g} ps: "
                            "too short a run for the error of a second run)"
                        )
                    if reference_diffusion is not None:
                        d_ref, dd_ref = reference_diffusion
                        rel = relative_error(d.D, d.D_error, float(d_ref), dd_ref)
                        row["diffusion_rel_error"] = rel.value
                        row["diffusion_rel_error_err"] = rel.error
            vacf_res = vacf.result() if vacf.n_frames >= 2 else None
            if vacf_res is not None and ref_vacf is not None:
                m, err = _vacf_metric(vacf_res, ref_vacf)
                row["vacf_error"], row["vacf_error_err"] = m.value, err
            rows.append(row)
            runs.append(SweepRun(integrator, dt, "ok", rdf_res, msd_res, th, vacf_res))
    finally:
        numba.set_num_threads(previous_threads)
    return SweepResult(rows=rows, runs=runs, columns=SWEEP_COLUMNS, units=dict(SWEEP_UNITS))


# ---------------------------------------------------------------------------------------------
# the largest safe time step

#: Tolerance of the thermostat error |⟨k_BT⟩/k_BT − 1| of :func:`recommend_dt`.
KT_TOLERANCE = 0.01
#: Standard errors of slack in every comparison of :func:`recommend_dt`. Three, not two: the rule
#: makes five comparisons at each of ~6 swept steps, and at 2 σ each a sweep of a model with no
#: time-step error at all stops early by chance most of the time (star_melt_small, 3 CG seeds
#: of 400 ps at Δt = 0.01–0.64 ps: 2 σ picked 0.02, 0.02 and 0.16 ps; benchmarks/dt_limits.py)
NOISE_SIGMAS = 3.0

#: The rule of :func:`recommend_dt`, in one sentence.
DT_RULE = (
    "the largest swept time step (cost per ps goes as 1/dt, so the cheapest) at which it and "
    "every smaller one ran stably with |<k_BT>/k_BT - 1| <= 1 % + 3 sigma, and against the "
    "smaller steps that passed (pooled, weighted by their errors) |kT_conf - kT_conf_ref| <= "
    "3 sigma, |D - D_ref| <= 3 sigma, RDF error <= RDF error_ref + 3 sigma and VACF error <= "
    "VACF error_ref + 3 sigma, sigma combining the errors compared (time blocks and particle "
    "subsets, the larger, Student-t)"
)

#: The criteria of :func:`recommend_dt`, in the order it checks them: which error each compares.
DT_CRITERIA = ("kT", "kT_configurational", "rdf", "diffusion", "vacf")


@dataclass(frozen=True)
class TimeStepChoice:
    """What :func:`recommend_dt` chose: ``dt`` (ps; None when not even the smallest step meets
    the rule), the ``integrator``, the reference (smallest) step ``reference_dt``, the
    ``rule`` (one sentence), and per swept step a check ``{"dt", "passed", "failed"}`` with
    ``failed`` the criteria it misses (``unstable`` or those of :data:`DT_CRITERIA`);
    ``stopped_by`` the criteria the first failing step above the choice misses (empty when
    the largest swept step passes)."""

    dt: float | None
    integrator: str
    reference_dt: float | None
    rule: str
    checks: tuple[dict[str, Any], ...]
    reason: str
    stopped_by: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "dt": self.dt,
            "stopped_by": list(self.stopped_by),
            "integrator": self.integrator,
            "reference_dt": self.reference_dt,
            "rule": self.rule,
            "checks": [dict(c) for c in self.checks],
            "reason": self.reason,
            "units": {"dt": "ps", "reference_dt": "ps"},
        }


def _finite(x: Any) -> bool:
    return x is not None and isinstance(x, int | float) and math.isfinite(float(x))


def _sigma(*errors: Any) -> float:
    """√(Σ σ²) of the finite errors (a missing error counts as 0)."""
    return math.sqrt(sum(float(e) ** 2 for e in errors if _finite(e)))


#: the row entries :func:`recommend_dt` compares with the reference (its pooled passing steps)
_COMPARED = ("kT_configurational", "diffusion", "rdf_error", "vacf_error")


def _pooled(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The reference of :func:`recommend_dt`: per compared entry, the inverse-variance weighted
    mean of the ``rows`` that have it and its error, (Σ w)^−½ (the rows' mean when an error is
    missing, with the largest stated error)."""
    out: dict[str, Any] = {}
    for key in _COMPARED:
        have = [r for r in rows if _finite(r.get(key))]
        if not have:
            continue
        errors = [r.get(f"{key}_err") for r in have]
        if all(_finite(e) and e > 0 for e in errors):
            w = np.array([1.0 / float(e) ** 2 for e in errors])
            x = np.array([float(r[key]) for r in have])
            out[key], out[f"{key}_err"] = float((w * x).sum() / w.sum()), float(w.sum() ** -0.5)
        else:
            out[key] = float(np.mean([float(r[key]) for r in have]))
            finite = [float(e) for e in errors if _finite(e)]
            out[f"{key}_err"] = max(finite) if finite else math.nan
    return out


def _failed(row: dict[str, Any], ref: dict[str, Any], kT_tolerance: float, n: float) -> list[str]:
    if row.get("status") != "ok":
        return ["unstable"]
    failed = []
    kT_err = row.get("kT_error")
    if not _finite(kT_err) or kT_err > kT_tolerance + n * _sigma(row.get("kT_error_err")):
        failed.append("kT")
    # a difference from the reference run within n σ of both
    for name, key in (("kT_configurational", "kT_configurational"), ("diffusion", "diffusion")):
        if _finite(row.get(key)) and _finite(ref.get(key)):
            slack = n * _sigma(row.get(f"{key}_err"), ref.get(f"{key}_err"))
            if abs(row[key] - ref[key]) > slack:
                failed.append(name)
    # an error against the MD no larger than the reference run's + n σ of both
    for name, key in (("rdf", "rdf_error"), ("vacf", "vacf_error")):
        if _finite(row.get(key)) and _finite(ref.get(key)):
            slack = n * _sigma(row.get(f"{key}_err"), ref.get(f"{key}_err"))
            if row[key] > ref[key] + slack:
                failed.append(name)
    order = {c: k for k, c in enumerate(DT_CRITERIA)}
    return sorted(failed, key=order.__getitem__)


def recommend_dt(
    rows: Sequence[dict[str, Any]],
    integrator: str,
    *,
    kT_tolerance: float = KT_TOLERANCE,
    n_sigma: float = NOISE_SIGMAS,
) -> TimeStepChoice:
    """The cheapest time step of an :func:`engine_sweep` whose errors stay within the noise.

    Of the ``rows`` of ``integrator``, sorted by Δt, the smallest Δt is the reference (its
    time-step error is the smallest there is); each larger step is compared with the pooled
    steps below it that passed (inverse-variance weighted means and their errors: they hold no
    time-step error the rule can see, so pooling them takes the noise of a single reference run
    out of every comparison). A step passes when its run was stable and

    * |⟨k_BT⟩/k_BT − 1| ≤ ``kT_tolerance`` + n σ (σ: that error's standard error);
    * |k_BT_conf − k_BT_conf,ref| ≤ n σ: the configurational temperature (⟨|∇U|²⟩/⟨∇²U⟩ of
      the conservative forces) is the first to feel a step too large for the forces;
    * its RDF error against the MD target ≤ that of the reference + n σ (σ combining both
      runs' standard errors): the time step adds no structural error beyond the model's own;
    * |D − D_ref| ≤ n σ (both D errors combined: time blocks and particle subsets, the
      larger, Student-t, as the ``dpd`` stage states D_CG's), and
    * its VACF error against the MD ≤ that of the reference + n σ: D and the VACF catch a
      poorly integrated friction;

    with n = ``n_sigma``. The choice is the largest Δt such that it and every smaller step pass
    (a failure at some Δt is not forgiven by a pass at a larger one); the cost per simulated ps
    goes as 1/Δt, so it is the cheapest. None when the reference itself fails (stated in
    ``reason``). Criteria without data (no reference RDF, no D) are not applied.
    """
    mine = sorted((r for r in rows if r.get("integrator") == integrator), key=lambda r: r["dt"])
    if not mine:
        raise ValueError(f"no sweep rows of integrator {integrator!r}")
    ref = mine[0]
    checks: list[dict[str, Any]] = []
    chosen: float | None = None
    prefix = True
    passing: list[dict[str, Any]] = []
    for row in mine:
        failed = _failed(row, _pooled(passing or [ref]), kT_tolerance, n_sigma)
        checks.append({"dt": float(row["dt"]), "passed": not failed, "failed": failed})
        prefix = prefix and not failed
        if prefix:
            chosen = float(row["dt"])
            passing.append(row)
    stopped_by: tuple[str, ...] = ()
    if chosen is None:
        stopped_by = tuple(checks[0]["failed"])
        reason = (
            f"the smallest swept dt, {ref['dt']:g} ps, fails ({', '.join(checks[0]['failed'])}): "
            "sweep smaller time steps"
        )
    else:
        larger = [c for c in checks if c["dt"] > chosen]
        if larger and larger[0]["failed"]:
            stopped_by = tuple(larger[0]["failed"])
        reason = f"dt = {chosen:g} ps" + (
            f"; {larger[0]['dt']:g} ps fails ({', '.join(larger[0]['failed'])})"
            if larger and larger[0]["failed"]
            else ("; the largest swept" if not larger else "")
        )
    return TimeStepChoice(
        dt=chosen,
        integrator=integrator,
        reference_dt=float(ref["dt"]),
        rule=DT_RULE,
        checks=tuple(checks),
        reason=reason,
        stopped_by=stopped_by,
    )

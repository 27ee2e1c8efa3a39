"""Pressure matching of a CG pair model after its structural route (issue 17 item 2;
docs/design.md §5).

The structural routes (BI, IBI, FM) fit g(r) or the mean force; none fits the pressure, and
for soft blobs of many atoms the conservative virial pressure of the CG model falls far below
the MD's. Two corrections, chosen by ``[estimate.pressure] route``:

``"ramp"`` — a linear ramp ΔU(r) = A (1 − r/r_c) on every pair (Wang et al. 2009), its
amplitude driven by the target instead of a fixed prefactor. At fixed structure the ramp's
force A/r_c adds to the virial pressure

    ∂P/∂A = 1/(3 V r_c) ⟨Σ_{pairs, r < r_c} r⟩
          = 2π/3 Σ_{a ≤ b} c_ab ρ_a ρ_b / r_c^{ab} ∫₀^{r_c^{ab}} r³ g_ab(r) dr,

c_aa = 1, c_ab = 2 (a ≠ b), in kJ mol⁻¹ nm⁻³ per kJ mol⁻¹ (:func:`ramp_pressure_slope`, with
ρ_a² → N_a (N_a − 1)/V², the pair density g is normalised by). Each
iteration k runs the engine with U_k, measures the conservative pressure P_k and g_k, takes
the Newton step A_{k+1} = A_k + (P_MD − P_k)/(∂P/∂A)_k from the measured g_k, and (with
``restore_structure``) adds the IBI update k_BT ln(g_k/g_target) of the bins beyond the noise
(:func:`~mzdpd.estimators.ibi.update.pair_update`) so that the structure the ramp moves is
pulled back. It stops when |P_k/P_MD − 1| ≤ ``tolerance`` and ε_k ≤ 2 noise_k, or after
``iterations`` runs, and keeps the iteration that met both (else the one of the smallest
pressure error among those with ε_k ≤ 2 noise_k, else the smallest pressure error): its model
is the one that was run and measured. Henderson's theorem says that a pair potential fixes
g(r): the ramp can reach P_MD only as far as the structure tolerates it within its noise.

``"volume"`` — a volume term U₀(V) in the CG Hamiltonian (Das & Andersen 2010). At fixed V it
adds Π₀ = −dU₀/dV to the pressure and nothing to the forces, so the structure and dynamics are
those of the structural route. From MD at one state point Π₀ = P_MD − P_CG (the structural
model's conservative pressure, one engine run) is fitted there by construction; the model's
compressibility is then the pair model's, not the MD's (that needs dΠ₀/dV: MD at another
density or NPT volume fluctuations). The engine adds Π₀ to its thermo pressures
(:attr:`mzdpd.model.CGModel.volume_pressure`).

Units: r nm, U kJ/mol, f kJ mol⁻¹ nm⁻¹, P and Π₀ kJ mol⁻¹ nm⁻³, ρ nm⁻³, k_BT kJ/mol.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mzdpd.analysis import RadialDistribution, RDFSampler
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators.ibi.update import force_from_potential, pair_update, shift_to_cutoff
from mzdpd.estimators.rdf import EstimatorError
from mzdpd.model.cgmodel import CGModel, TabulatedForce

__all__ = [
    "MeasuredRun",
    "PressureMatchResult",
    "PressureMatchStep",
    "corrected_model",
    "match_pressure_ramp",
    "measure_model",
    "ramp_pressure_slope",
]

_SQRT_2_PI = math.sqrt(2.0 / math.pi)


@dataclass(frozen=True)
class PressureMatchStep:
    """One engine run of the ramp iteration: the ramp amplitude ``amplitude`` (kJ/mol) it ran
    with, its conservative pressure and block error (kJ mol⁻¹ nm⁻³), the RDF error ε and its
    noise (pair-count weighted over the pairs, as IBI's), ∂P/∂A of its g (nm⁻³) and wall time."""

    index: int
    amplitude: float
    pressure: float
    pressure_error: float
    rdf_error: float
    rdf_noise: float
    slope: float
    wall_s: float


@dataclass(frozen=True, eq=False)
class PressureMatchResult:
    """The corrected model (that of step ``best``), every step, and why it stopped
    (``"matched"``: pressure within the tolerance and ε ≤ 2 noise; ``"iterations"``)."""

    model: CGModel
    steps: tuple[PressureMatchStep, ...]
    best: int
    status: str
    target_pressure: float

    @property
    def amplitude(self) -> float:
        return self.steps[self.best].amplitude

    @property
    def message(self) -> str | None:
        """Why the ramp did not match (None when it did): what it reached and what it kept."""
        if self.status == "matched":
            return None
        kept = self.steps[self.best]
        closest = min(self.steps, key=lambda s: abs(s.pressure / self.target_pressure - 1.0))
        return (
            f"pressure ramp: no run reached P_MD = {self.target_pressure:.4g} kJ/mol/nm^3 within "
            f"the tolerance with the RDF error within 2x its noise in {len(self.steps)} runs "
            f"(closest pressure {closest.pressure:.4g} at A = {closest.amplitude:.4g} kJ/mol, "
            f"RDF error {closest.rdf_error:.3g} against noise {closest.rdf_noise:.3g}); kept run "
            f"{kept.index} (A = {kept.amplitude:.4g} kJ/mol, P = {kept.pressure:.4g}, RDF error "
            f"{kept.rdf_error:.3g}): a pair potential fixes g(r), and this pressure needs more "
            'than the structure tolerates; estimate.pressure.route = "volume" fits it without '
            "a force"
        )


@dataclass(frozen=True, eq=False)
class MeasuredRun:
    """What :func:`measure_model` measured: mean conservative pressure and its block error
    (kJ mol⁻¹ nm⁻³), g and its errors (T, T, n), beads per type, the volume (nm³) and the
    final state."""

    pressure: float
    pressure_error: float
    g: np.ndarray  # (T, T, n)
    g_error: np.ndarray
    counts: np.ndarray  # (T,) beads per type
    volume: float  # nm³
    state: State


def ramp_pressure_slope(
    r: np.ndarray, g: np.ndarray, counts: Sequence[float], volume: float, cutoff: np.ndarray
) -> float:
    """∂P/∂A (nm⁻³) of the ramp A (1 − r/r_c) at fixed structure (module docstring), with the
    pair densities of g's own normalisation, N_a (N_a − 1)/V² for a = a and N_a N_b/V² for
    a ≠ b in place of ρ_a ρ_b: ``r`` the bin centres (equal bins from 0), ``g`` (T, T, n),
    ``counts`` N_a per type, ``volume`` V (nm³), ``cutoff`` (T, T) r_c^{ab} (nm)."""
    r = np.asarray(r, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    dr = float(r[1] - r[0])
    n_types = g.shape[0]
    slope = 0.0
    for a in range(n_types):
        for b in range(a, n_types):
            rc = float(cutoff[a, b])
            inside = r < rc
            integral = float(np.sum(r[inside] ** 3 * g[a, b][inside]) * dr)
            pairs = counts[a] * (counts[a] - 1.0) if a == b else 2.0 * counts[a] * counts[b]
            slope += 2.0 * math.pi / 3.0 * pairs / volume**2 / rc * integral
    return slope


def _rdf_error(
    g: np.ndarray, ge: np.ndarray, g_target: np.ndarray, ge_target: np.ndarray, dr: float, w
) -> tuple[float, float]:
    """(ε, noise) weighted over the pairs a ≤ b by ``w`` (IBI's measure)."""
    n_types = g.shape[0]
    num = den = noise = 0.0
    for a in range(n_types):
        for b in range(a, n_types):
            norm = float(np.sum(g_target[a, b]) * dr)
            num += w[a, b] * float(np.sum(np.abs(g[a, b] - g_target[a, b])) * dr)
            noise += w[a, b] * _SQRT_2_PI * float(np.sum(np.hypot(ge[a, b], ge_target[a, b])) * dr)
            den += w[a, b] * norm
    return num / den, noise / den


def measure_model(
    model: CGModel,
    state: State,
    kT: float,
    r_max: float,
    n_bins: int,
    *,
    integrator: str = "shardlow",
    dt: float = 0.02,
    equilibration_steps: int = 500,
    production_steps: int = 5000,
    interval: int = 10,
    seed: int = 0,
    n_blocks: int = 5,
) -> MeasuredRun:
    """One engine run of ``model`` from ``state``: mean conservative pressure with its block
    error, g(r) of every type pair in ``n_bins`` equal bins on [0, ``r_max``], the final state."""
    engine = DPDEngine(model, integrator=integrator, dt=dt, kT=kT, seed=seed)
    state = state.copy()
    state.forces = None  # the forces of another model
    if equilibration_steps > 0:
        state = engine.run(state, equilibration_steps, thermo_interval=100).state
    rdf = RadialDistribution(len(model.bead_types), r_max, n_bins)
    run = engine.run(
        state, production_steps, thermo_interval=interval, samplers=[RDFSampler(rdf, interval)]
    )
    res = rdf.result(n_blocks)
    p = np.asarray(run.thermo.pressure_conservative)[1:]
    blocks = np.array([b.mean() for b in np.array_split(p, n_blocks) if b.size])
    p_err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else math.nan
    counts = np.bincount(np.asarray(run.state.types), minlength=len(model.bead_types))
    return MeasuredRun(
        float(p.mean()),
        p_err,
        np.array(res.g),
        np.array(res.g_error),
        counts.astype(float),
        float(run.state.volume),
        run.state,
    )


def corrected_model(
    model: CGModel,
    amplitude: float,
    corrections: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> CGModel:
    """``model`` with the ramp force A/r_c on every pair and the IBI force corrections
    (``corrections[pair name]`` = (grid, δf)) added to the conservative force, on the union of
    the pair's own table points below r_c and the correction grid."""
    pairs = []
    corrections = corrections or {}
    for p in model.pairs:
        rc = p.cutoff
        grid, df = corrections.get(p.name, (np.array([0.0, rc]), np.zeros(2)))
        own = getattr(p.conservative, "r", None)
        points = grid if own is None else np.union1d(grid, np.asarray(own)[np.asarray(own) < rc])
        points = np.union1d(points, np.linspace(0.0, rc, 401))
        f = np.zeros(points.size)
        if p.conservative is not None:
            # at r_c itself the limit from below (force() is 0 at and beyond r_c)
            f = p.conservative.force(np.minimum(points, rc * (1.0 - 1e-12)), rc)
        f = f + amplitude / rc + np.interp(points, grid, df)
        pairs.append(dataclasses.replace(p, conservative=TabulatedForce(points, f)))
    return dataclasses.replace(model, pairs=tuple(pairs))


def match_pressure_ramp(
    model: CGModel,
    state: State,
    kT: float,
    target_pressure: float,
    target_r: np.ndarray,
    target_g: np.ndarray,
    target_g_error: np.ndarray,
    *,
    iterations: int = 6,
    tolerance: float = 0.05,
    restore_structure: bool = True,
    relaxation: float = 1.0,
    integrator: str = "shardlow",
    dt: float = 0.02,
    equilibration_steps: int = 500,
    production_steps: int = 5000,
    seed: int = 0,
    n_sigma: float = 3.0,
    g_floor: float = 1e-3,
    smooth_window: int = 7,
    log: Callable[[str], None] | None = None,
) -> PressureMatchResult:
    """The ramp route (module docstring) from the structural model ``model``. ``target_g`` and
    ``target_g_error`` are (T, T, n) (or (n,) for one type) on the bin centres ``target_r``;
    ``relaxation`` multiplies the Newton step of A; iteration k uses ``seed + k``; ``log``
    gets one line per run."""
    r = np.asarray(target_r, dtype=np.float64)
    g_t = np.asarray(target_g, dtype=np.float64)
    ge_t = np.asarray(target_g_error, dtype=np.float64)
    if g_t.ndim == 1:
        g_t, ge_t = g_t[None, None], ge_t[None, None]
    n_types = len(model.bead_types)
    if g_t.shape[:2] != (n_types, n_types) or g_t.shape[2] != r.size:
        raise EstimatorError(
            f"pressure ramp: the target g has shape {g_t.shape}, the model {n_types} bead types"
        )
    if not (math.isfinite(target_pressure) and target_pressure != 0.0):
        raise EstimatorError(
            f"pressure ramp: the MD pressure {target_pressure} is not a finite non-zero value; "
            "give trajectory.pressure or use estimate.pressure.route = none"
        )
    if iterations < 1 or not 0.0 < relaxation <= 1.0:
        raise EstimatorError("pressure ramp: need iterations >= 1 and relaxation in (0, 1]")
    dr = float(r[1] - r[0])
    r_max = float(r.size * dr)
    cutoff = np.zeros((n_types, n_types))
    for p in model.pairs:
        a, b = model.type_index(p.type_a), model.type_index(p.type_b)
        cutoff[a, b] = cutoff[b, a] = p.cutoff
    types = np.asarray(state.types)
    counts = np.bincount(types, minlength=n_types).astype(float)
    weights = np.array(
        [[counts[a] * (counts[a] - 1) / 2 if a == b else counts[a] * counts[b] for b in
          range(n_types)] for a in range(n_types)]
    )  # fmt: skip
    grids = {}
    for p in model.pairs:
        k_end = int(np.searchsorted(r, p.cutoff, side="left"))
        grids[p.name] = (np.concatenate([[0.0], r[:k_end], [p.cutoff]]), k_end)
    potential = {name: np.zeros(grid.size) for name, (grid, _) in grids.items()}
    amplitude = 0.0
    steps: list[PressureMatchStep] = []
    models: list[CGModel] = []
    status = "iterations"
    for k in range(iterations):
        t0 = time.perf_counter()
        corrections = {
            name: (grids[name][0], force_from_potential(grids[name][0], u))
            for name, u in potential.items()
        }
        current = corrected_model(model, amplitude, corrections)
        m = measure_model(
            current,
            state,
            kT,
            r_max,
            r.size,
            integrator=integrator,
            dt=dt,
            equilibration_steps=equilibration_steps,
            production_steps=production_steps,
            seed=seed + k,
        )
        state = m.state
        slope = ramp_pressure_slope(r, m.g, m.counts, m.volume, cutoff)
        eps, noise = _rdf_error(m.g, m.g_error, g_t, ge_t, dr, weights)
        steps.append(
            PressureMatchStep(
                k, amplitude, m.pressure, m.pressure_error, eps, noise, slope,
                time.perf_counter() - t0,
            )
        )  # fmt: skip
        models.append(current)
        if log is not None:
            log(
                f"pressure ramp {k}: A = {amplitude:.4g} kJ/mol, P = {m.pressure:.4g} ± "
                f"{m.pressure_error:.2g} (MD {target_pressure:.4g}), RDF error {eps:.3g} "
                f"(noise {noise:.3g})"
            )
        if abs(m.pressure / target_pressure - 1.0) <= tolerance and eps <= 2.0 * noise:
            status = "matched"
            break
        if not (slope > 0.0 and math.isfinite(m.pressure)):
            break
        amplitude += relaxation * (target_pressure - m.pressure) / slope
        if restore_structure:
            for p in model.pairs:
                a, b = model.type_index(p.type_a), model.type_index(p.type_b)
                grid, k_end = grids[p.name]
                u, _ = pair_update(
                    potential[p.name], m.g[a, b], m.g_error[a, b], g_t[a, b], ge_t[a, b], r,
                    grid, k_end, alpha=1.0, kT=kT, n_sigma=n_sigma, g_floor=g_floor,
                    smooth_window=smooth_window,
                )  # fmt: skip
                potential[p.name] = shift_to_cutoff(grid, p.cutoff, u)
    best = _best_step(steps, target_pressure, tolerance)
    return PressureMatchResult(models[best], tuple(steps), best, status, float(target_pressure))


def _best_step(steps: Sequence[PressureMatchStep], target: float, tolerance: float) -> int:
    def p_err(s: PressureMatchStep) -> float:
        return abs(s.pressure / target - 1.0) if math.isfinite(s.pressure) else math.inf

    both = [s for s in steps if p_err(s) <= tolerance and s.rdf_error <= 2.0 * s.rdf_noise]
    if both:
        return min(both, key=lambda s: s.rdf_error).index
    structural = [s for s in steps if s.rdf_error <= 2.0 * s.rdf_noise]
    pool = structural or list(steps)
    return min(pool, key=p_err).index

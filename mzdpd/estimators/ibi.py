"""Iterative Boltzmann inversion (IBI) with the built-in DPD engine (DESIGN §5).

One bead type, one type pair (A–A) only, for now: the target is a single g(r) and the model a
single :class:`~mzdpd.model.PairInteraction`. Multi-component IBI is not implemented.

Grid. The potential lives on ``r = [0, bin centres below r_c, r_c]`` of the target RDF (equal
bins from 0, the bins :class:`~mzdpd.dpd.observables.RadialDistribution` makes).

Start. U₀ = :func:`~mzdpd.estimators.boltzmann.boltzmann_inversion` of the target (−k_BT ln g
with its repulsive core where g is not reliably positive).

Iteration k. Run the engine (integrator ``"shardlow"``, friction ``friction``) with the force
table of U_k: ``equilibration_steps`` steps, then ``production_steps`` steps sampling g_k every
``rdf_interval`` steps in the bins of the target (block errors over ``n_blocks`` blocks) and the
mean pressure P_k (thermo every ``rdf_interval`` steps). Then::

    ΔU(r_j) = α k_BT ln(g_k(r_j) / g_target(r_j))   on the *updated* bins, where both
                                                    g > max(n_sigma σ, g_floor)
    ΔU(r)   = linear interpolation of ΔU between updated bins, held constant beyond the first
              and last of them (never log 0; in the core, where g = 0, U_k keeps its shape and
              its force, only shifted so that U stays continuous)
    U_{k+1} = U_k + ΔU + ΔU_P,   then shifted so that U_{k+1}(r_c) = 0
    f_{k+1} = −dU_{k+1}/dr       (``np.gradient`` on the non-uniform grid, second order)

Pressure correction (optional, ``pressure_target`` in kJ mol⁻¹ nm⁻³; Reith et al. 2003,
Wang et al. 2009 ramp)::

    ΔU_P(r) = A (1 − r/r_c),
    A = −pressure_alpha · sign(P_k − P_target) · min(k_BT, |P_k − P_target|/ρ)

with ρ = N/V the number density (|ΔP|/ρ is an energy, kJ/mol), so that |A| never exceeds
``pressure_alpha`` k_BT (0.1 k_BT by default, the usual cap) and shrinks near the target.
A > 0 (too low pressure) adds a repulsive ramp, A < 0 an attractive one.

Error and its noise. With ∫ over the target bins (r < r_max)::

    ε_k     = ∫ |g_k − g_target| dr / ∫ g_target dr
    noise_k = √(2/π) ∫ √(σ_k² + σ_target²) dr / ∫ g_target dr

noise_k is the expected ε_k when g_k and g_target differ only by their (Gaussian, independent
bin) sampling errors: E|X| = √(2/π) s for X ~ N(0, s²).

Convergence (exact criterion). After iteration k:

* **converged** when ε_k <= ``convergence_factor`` · noise_k (default 2): the residual is
  within the statistical noise of the RDFs; stop.
* **stalled** when |ε_k − ε_{k−1}| <= noise_target and |ε_{k−1} − ε_{k−2}| <= noise_target
  (noise_target = √(2/π) ∫ σ_target dr / ∫ g_target dr) while ε_k is still above the converged
  threshold: the change is below the noise of the target for two iterations; stop, not
  converged, with a warning (often a cutoff where g(r_c) ≠ 1, see DESIGN §5).
* **diverged** when ε grew in 3 iterations in a row; stop with a warning.
* otherwise stop after ``max_iterations`` runs with a warning.

The result's ``best_index`` is the iteration of smallest ε, and ``pair`` is built from that
iteration's potential (the one that produced its g_k), not from the untested next update.

Checkpoints. With ``checkpoint_dir``, each finished iteration k is written atomically
(:func:`mzdpd.io.atomic.atomic_output`) to ``iteration_{k:03d}.npz``: its record, the next
potential U_{k+1} and the final engine state. :meth:`IterativeBoltzmannInversion.run` with the
same directory loads the existing files and continues with iteration k + 1 from that state (the
``initial_state`` argument is then only used if there is no checkpoint).
"""

from __future__ import annotations

import math
import os
import warnings as _warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.dpd.observables import RadialDistribution
from mzdpd.estimators.boltzmann import PotentialTable, boltzmann_inversion, to_pair_interaction
from mzdpd.estimators.rdf import EstimatorError, EstimatorWarning
from mzdpd.io.atomic import atomic_output
from mzdpd.model.cgmodel import (
    CGModel,
    FrictionTerm,
    PairInteraction,
    TabulatedForce,
    WeightFriction,
)

__all__ = ["IBIIteration", "IBIResult", "IterativeBoltzmannInversion"]

_SQRT_2_PI = math.sqrt(2.0 / math.pi)
_DEFAULT_FRICTION = WeightFriction(4.5)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class IBIIteration:
    """One IBI iteration k: the potential U_k that was run and what it produced.

    r, potential, force : the grid (nm), U_k (kJ/mol, U(r_c) = 0) and f_k = −dU_k/dr.
    rdf_g, rdf_error : g_k and its block error in the target bins.
    error, error_noise : ε_k and noise_k (module docstring).
    pressure, pressure_error : mean P_k and its block error, kJ mol⁻¹ nm⁻³.
    pressure_shift : amplitude A of the pressure ramp applied after this iteration (kJ/mol).
    n_updated : number of bins where the update ln(g_k/g_target) was applied.
    """

    index: int
    r: np.ndarray
    potential: np.ndarray
    force: np.ndarray
    rdf_g: np.ndarray
    rdf_error: np.ndarray
    error: float
    error_noise: float
    pressure: float
    pressure_error: float
    pressure_shift: float
    n_updated: int

    def __post_init__(self) -> None:
        for name in ("r", "potential", "force", "rdf_g", "rdf_error"):
            object.__setattr__(self, name, _ro(getattr(self, name)))


@dataclass(frozen=True, eq=False)
class IBIResult:
    """What :meth:`IterativeBoltzmannInversion.run` returns.

    iterations : every iteration run (including resumed ones), in order.
    best_index : index into ``iterations`` of the smallest ε.
    converged : True when the convergence criterion was met.
    status : ``"converged" | "stalled" | "diverged" | "max_iterations"``.
    pair : the A–A :class:`~mzdpd.model.PairInteraction` of the best iteration.
    table : its :class:`~mzdpd.estimators.boltzmann.PotentialTable`.
    final_state : the engine state after the last iteration.
    warnings : messages also issued as :class:`EstimatorWarning`.
    """

    iterations: tuple[IBIIteration, ...]
    best_index: int
    converged: bool
    status: str
    pair: PairInteraction
    table: PotentialTable
    final_state: State
    warnings: tuple[str, ...]

    @property
    def best(self) -> IBIIteration:
        return self.iterations[self.best_index]

    @property
    def errors(self) -> np.ndarray:
        return np.array([it.error for it in self.iterations])


class _RDFSampler:
    def __init__(self, rdf: RadialDistribution, interval: int) -> None:
        self.rdf = rdf
        self.interval = int(interval)

    def sample(self, state: State) -> None:
        self.rdf.accumulate(state.positions, state.box, state.types)


class IterativeBoltzmannInversion:
    """IBI for one bead type (A–A pair only); see the module docstring for every rule.

    Parameters
    ----------
    target_r, target_g, target_g_error : target RDF on equal bins from 0 (bin centres, nm).
    kT : k_BT, kJ/mol.
    cutoff : r_c, nm, within the target range.
    bead_type, mass : name and mass (amu) of the bead type.
    friction : parallel friction of the runs (amu/ps).
    alpha : IBI damping α in (0, 1].
    max_iterations : maximum number of engine runs (iterations), including resumed ones.
    pressure_target, pressure_alpha : the optional pressure ramp (None: off).
    dt : time step, ps. equilibration_steps, production_steps, rdf_interval : per iteration.
    seed : noise seed; iteration k uses ``seed + k``.
    n_blocks, n_sigma, g_floor, convergence_factor : error blocks, reliable-bin rule,
        converged threshold (module docstring).
    """

    def __init__(
        self,
        target_r: np.ndarray,
        target_g: np.ndarray,
        target_g_error: np.ndarray,
        kT: float,
        cutoff: float,
        *,
        bead_type: str = "A",
        mass: float = 1.0,
        friction: FrictionTerm = _DEFAULT_FRICTION,
        alpha: float = 0.5,
        max_iterations: int = 20,
        pressure_target: float | None = None,
        pressure_alpha: float = 0.1,
        dt: float = 0.02,
        equilibration_steps: int = 500,
        production_steps: int = 2000,
        rdf_interval: int = 10,
        seed: int = 0,
        n_blocks: int = 5,
        n_sigma: float = 3.0,
        g_floor: float = 1e-3,
        convergence_factor: float = 2.0,
    ) -> None:
        self.r = np.asarray(target_r, dtype=np.float64)
        self.g_target = np.asarray(target_g, dtype=np.float64)
        self.g_target_error = np.asarray(target_g_error, dtype=np.float64)
        n = self.r.size
        if self.r.ndim != 1 or n < 3 or self.g_target.shape != (n,):
            raise EstimatorError("IBI: target_r and target_g must be 1-D of one length >= 3")
        if self.g_target_error.shape != (n,):
            raise EstimatorError("IBI: target_g_error must have the shape of target_g")
        dr = self.r[1] - self.r[0]
        if not np.allclose(self.r, (np.arange(n) + 0.5) * dr, rtol=1e-9, atol=1e-12 * dr):
            raise EstimatorError("IBI: target_r must be the centres of equal bins from r = 0")
        self.dr = float(dr)
        self.r_max = float(n * dr)
        self.kT = float(kT)
        self.cutoff = float(cutoff)
        if not 0.0 < alpha <= 1.0:
            raise EstimatorError(f"IBI: alpha = {alpha} must lie in (0, 1]")
        if max_iterations < 1 or production_steps < rdf_interval or rdf_interval < 1:
            raise EstimatorError("IBI: need max_iterations >= 1, production_steps >= rdf_interval")
        self.bead_type = bead_type
        self.mass = float(mass)
        self.friction = friction
        self.alpha = float(alpha)
        self.max_iterations = int(max_iterations)
        self.pressure_target = None if pressure_target is None else float(pressure_target)
        self.pressure_alpha = float(pressure_alpha)
        self.dt = float(dt)
        self.equilibration_steps = int(equilibration_steps)
        self.production_steps = int(production_steps)
        self.rdf_interval = int(rdf_interval)
        self.seed = int(seed)
        self.n_blocks = int(n_blocks)
        self.n_sigma = float(n_sigma)
        self.g_floor = float(g_floor)
        self.convergence_factor = float(convergence_factor)

        self.bi_table = boltzmann_inversion(
            self.r,
            self.g_target,
            self.g_target_error,
            self.kT,
            cutoff=self.cutoff,
            g_floor=self.g_floor,
            n_sigma=self.n_sigma,
        )
        self._k_end = int(np.searchsorted(self.r, self.cutoff, side="left"))
        self.grid = np.concatenate([[0.0], self.r[: self._k_end], [self.cutoff]])
        if self.grid[1] <= 0.0 or self.grid[-2] >= self.cutoff:
            raise EstimatorError("IBI: degenerate grid")  # pragma: no cover
        self.initial_potential = self._shift(
            np.interp(self.grid, self.bi_table.r, self.bi_table.potential)
        )
        norm = float(np.sum(self.g_target) * self.dr)
        if norm <= 0.0:
            raise EstimatorError("IBI: the target g is zero everywhere")
        self._norm = norm
        self.target_noise = _SQRT_2_PI * float(np.sum(self.g_target_error) * self.dr) / norm

    # ---- pieces ----------------------------------------------------------------------------
    def _shift(self, u: np.ndarray) -> np.ndarray:
        """U(r_c) by linear extrapolation from the last two bins below r_c, then U − U(r_c)."""
        u = np.array(u, dtype=np.float64)
        ra, rb = self.grid[-3], self.grid[-2]
        ua, ub = u[-3], u[-2]
        u[-1] = ub + (ub - ua) * (self.cutoff - rb) / (rb - ra)
        return u - u[-1]

    def force_of(self, u: np.ndarray) -> np.ndarray:
        """f = −dU/dr on the grid (``np.gradient``, second order, non-uniform spacing)."""
        return -np.gradient(u, self.grid, edge_order=2)

    def table_of(self, u: np.ndarray, note: str) -> PotentialTable:
        first = int(np.searchsorted(self.grid, self.bi_table.valid_from - 1e-12))
        return PotentialTable(
            r=self.grid,
            potential=u,
            force=self.force_of(u),
            valid_from=float(self.grid[min(first, self.grid.size - 1)]),
            cutoff=self.cutoff,
            method="iterative_boltzmann_inversion",
            notes=(note,),
            warnings=(),
        )

    def _model(self, u: np.ndarray) -> CGModel:
        pair = PairInteraction(
            self.bead_type,
            self.bead_type,
            self.cutoff,
            TabulatedForce(self.grid.copy(), self.force_of(u)),
            self.friction,
        )
        return CGModel((self.bead_type,), (self.mass,), (pair,))

    def error(self, g: np.ndarray, g_error: np.ndarray) -> tuple[float, float]:
        """(ε, noise) of a measured g against the target (module docstring)."""
        eps = float(np.sum(np.abs(g - self.g_target)) * self.dr) / self._norm
        noise = _SQRT_2_PI * float(np.sum(np.hypot(g_error, self.g_target_error)) * self.dr)
        return eps, noise / self._norm

    def update(
        self, u: np.ndarray, g: np.ndarray, g_error: np.ndarray, pressure: float, density: float
    ) -> tuple[np.ndarray, float, int]:
        """U_{k+1} from U_k and g_k (and P_k): (U_{k+1}, pressure ramp A, bins updated)."""
        k = self._k_end
        gt, st = self.g_target[:k], self.g_target_error[:k]
        gk, sk = g[:k], g_error[:k]
        ok = (gt > np.maximum(self.n_sigma * st, self.g_floor)) & (
            gk > np.maximum(self.n_sigma * sk, self.g_floor)
        )
        du = np.zeros(self.grid.size)
        if np.any(ok):
            rc_bins = self.r[:k][ok]
            du_bins = self.alpha * self.kT * np.log(gk[ok] / gt[ok])
            du = np.interp(self.grid, rc_bins, du_bins)  # constant beyond the end bins
        a = 0.0
        if self.pressure_target is not None and math.isfinite(pressure):
            dp = pressure - self.pressure_target
            a = -self.pressure_alpha * math.copysign(1.0, dp) * min(self.kT, abs(dp) / density)
            du = du + a * (1.0 - self.grid / self.cutoff)
        return self._shift(u + du), a, int(np.count_nonzero(ok))

    def _iterate(self, index: int, u: np.ndarray, state: State) -> tuple[IBIIteration, State]:
        engine = DPDEngine(
            self._model(u), integrator="shardlow", dt=self.dt, kT=self.kT, seed=self.seed + index
        )
        if self.equilibration_steps > 0:
            state = engine.run(state, self.equilibration_steps, thermo_interval=100).state
        rdf = RadialDistribution(1, self.r_max, self.r.size)
        run = engine.run(
            state,
            self.production_steps,
            thermo_interval=self.rdf_interval,
            samplers=[_RDFSampler(rdf, self.rdf_interval)],
        )
        res = rdf.result(self.n_blocks)
        g, g_error = np.array(res.g[0, 0]), np.array(res.g_error[0, 0])
        p = np.asarray(run.thermo.pressure)[1:]
        pressure = float(np.mean(p))
        blocks = np.array([b.mean() for b in np.array_split(p, self.n_blocks) if b.size])
        p_err = float(np.std(blocks, ddof=1) / math.sqrt(blocks.size)) if blocks.size > 1 else 0.0
        eps, noise = self.error(g, g_error)
        density = run.state.n_particles / run.state.volume
        u_next, a, n_up = self.update(u, g, g_error, pressure, density)
        record = IBIIteration(
            index=index,
            r=self.grid,
            potential=u,
            force=self.force_of(u),
            rdf_g=g,
            rdf_error=g_error,
            error=eps,
            error_noise=noise,
            pressure=pressure,
            pressure_error=p_err,
            pressure_shift=a,
            n_updated=n_up,
        )
        self._next = u_next
        return record, run.state

    # ---- checkpoints -------------------------------------------------------------------------
    @staticmethod
    def _save(path: Path, it: IBIIteration, u_next: np.ndarray, state: State) -> None:
        with atomic_output(path) as tmp, open(tmp, "wb") as fh:
            np.savez(
                fh,
                index=it.index,
                r=it.r,
                potential=it.potential,
                force=it.force,
                rdf_g=it.rdf_g,
                rdf_error=it.rdf_error,
                error=it.error,
                error_noise=it.error_noise,
                pressure=it.pressure,
                pressure_error=it.pressure_error,
                pressure_shift=it.pressure_shift,
                n_updated=it.n_updated,
                next_potential=u_next,
                positions=state.positions,
                velocities=state.velocities,
                box=state.box,
                types=state.types,
                step=state.step,
                time=state.time,
            )

    def _load(self, directory: Path) -> tuple[list[IBIIteration], np.ndarray, State] | None:
        files = sorted(directory.glob("iteration_[0-9][0-9][0-9].npz"))
        if not files:
            return None
        records = []
        for i, f in enumerate(files):
            with np.load(f) as d:
                if int(d["index"]) != i or not np.allclose(d["r"], self.grid):
                    raise EstimatorError(
                        f"IBI checkpoint {f} does not belong to this run (index or grid differ); "
                        "use an empty checkpoint_dir"
                    )
                records.append(
                    IBIIteration(
                        index=i,
                        r=d["r"],
                        potential=d["potential"],
                        force=d["force"],
                        rdf_g=d["rdf_g"],
                        rdf_error=d["rdf_error"],
                        error=float(d["error"]),
                        error_noise=float(d["error_noise"]),
                        pressure=float(d["pressure"]),
                        pressure_error=float(d["pressure_error"]),
                        pressure_shift=float(d["pressure_shift"]),
                        n_updated=int(d["n_updated"]),
                    )
                )
                if i == len(files) - 1:
                    u_next = np.array(d["next_potential"])
                    state = State(
                        d["positions"],
                        d["velocities"],
                        d["box"],
                        d["types"],
                        step=int(d["step"]),
                        time=float(d["time"]),
                    )
        return records, u_next, state

    # ---- the loop ----------------------------------------------------------------------------
    def _status(self, records: list[IBIIteration]) -> str | None:
        eps = [it.error for it in records]
        last = records[-1]
        if last.error <= self.convergence_factor * last.error_noise:
            return "converged"
        if len(eps) >= 4 and all(eps[-i] > eps[-i - 1] for i in (1, 2, 3)):
            return "diverged"
        if len(eps) >= 3 and all(abs(eps[-i] - eps[-i - 1]) <= self.target_noise for i in (1, 2)):
            return "stalled"
        if len(records) >= self.max_iterations:
            return "max_iterations"
        return None

    def run(
        self, initial_state: State, checkpoint_dir: str | os.PathLike[str] | None = None
    ) -> IBIResult:
        """Iterate until a stop rule (module docstring) and return an :class:`IBIResult`."""
        messages: list[str] = list(self.bi_table.warnings)
        directory = None if checkpoint_dir is None else Path(checkpoint_dir)
        loaded = None if directory is None else self._load(directory)
        if loaded is None:
            records: list[IBIIteration] = []
            u, state = self.initial_potential, initial_state.copy()
        else:
            records, u, state = loaded
        status = self._status(records) if records else None
        while status is None:
            index = len(records)
            record, state = self._iterate(index, u, state)
            records.append(record)
            u = self._next
            if directory is not None:
                directory.mkdir(parents=True, exist_ok=True)
                self._save(directory / f"iteration_{index:03d}.npz", record, u, state)
            status = self._status(records)
        best = int(np.argmin([it.error for it in records]))
        last = records[-1]
        if status == "diverged":
            messages.append(
                f"IBI diverged: the RDF error grew 3 iterations in a row (now {last.error:.3g}); "
                f"keeping the best iteration {best} (error {records[best].error:.3g}); "
                "lower alpha or sample longer"
            )
        elif status == "stalled":
            messages.append(
                f"IBI stalled at error {last.error:.3g} > {self.convergence_factor:g} x noise "
                f"{last.error_noise:.3g}: the error changed by less than the target noise "
                f"{self.target_noise:.3g} twice; check g(r_c) = 1 and the cutoff (DESIGN §5)"
            )
        elif status == "max_iterations":
            messages.append(
                f"IBI did not converge in {self.max_iterations} iterations: error "
                f"{last.error:.3g} > {self.convergence_factor:g} x noise {last.error_noise:.3g}"
            )
        for m in messages[len(self.bi_table.warnings) :]:
            _warnings.warn(m, EstimatorWarning, stacklevel=2)
        table = self.table_of(records[best].potential, f"IBI iteration {best}, status {status}")
        pair = to_pair_interaction(
            table, self.bead_type, self.bead_type, friction_parallel=self.friction
        )
        return IBIResult(
            iterations=tuple(records),
            best_index=best,
            converged=status == "converged",
            status=status,
            pair=pair,
            table=table,
            final_state=state,
            warnings=tuple(messages),
        )

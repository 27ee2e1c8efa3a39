"""Benchmark: the estimators on the production star-melt MD output, error against wall time as a
function of the MD trajectory length used (issue 4, docs/design.md §5, §7).

Input: ``RUN/md/cg.h5md`` (100 star-centre beads, frames every 0.05 ps, group
``trajectory``, bead forces and pair forces) of the ``star_melt`` MD scene, in a run folder made
by ``mzdpd run configs/star_melt.toml --out RUN --until md`` (``--run-dir RUN``). For each fraction
f of the frames (the first f·T frames) it times and scores

* **BI**: the RDF of those frames and U = −k_BT ln g (:func:`boltzmann_inversion`);
* **IBI**: the same RDF, then a few IBI iterations with short engine runs
  (:class:`IterativeBoltzmannInversion`, from BI);
* **FM**: force matching of the mapped bead forces (:func:`force_matching_from_h5md`);
* **GK**: Green–Kubo γ∥(r), γ⊥(r) from the pair forces (:func:`friction_from_h5md`).

Error of a potential (docs/design.md §7): a CG run with it (the MD box and its last frame, engine
``shardlow``) gives g_CG, and ε = ∫|g_CG − g_MD| dr / ∫ g_MD dr over [0, r_c] against the RDF
of *all* MD frames; its noise is √(2/π) ∫ √(σ_CG² + σ_MD²) dr / ∫ g_MD dr. For IBI the run is
the best iteration's own (no extra run). Error of the friction: the relative difference of the
pair-averaged γ (weights: the origin counts n(r) of the bins) to the estimate from all frames
(the largest fraction with ``--quick``), and its relative block error.

Cutoff (docs/design.md §5): r_c must lie where g(r) has reached 1. ``--cutoff auto`` takes the first
upward crossing of g = 1 after the first minimum of the full-length RDF (linear interpolation
between bin centres); a ``cutoff_check`` row reports g there and at 7 nm ≈ 7 σ, and
Boltzmann inversion's own 4-bin check. The pair forces of the file are recorded up to their
mapping cutoff (read from the file), so the Green–Kubo cutoff is min(r_c, that).

Friction estimate. Star-centre pair forces have a slow part (the stars' shapes and
surroundings change on the time of their relative motion), so the running Green–Kubo integral
rises fast for ~0.1 ps (the fast, Markovian part) and then keeps creeping up: the plateau rule
of :class:`GreenKuboFriction` rarely finds a flat window (reported as ``bins_plateau``). The
benchmark therefore also reads γ(r) at one fixed lag τ*, the lag of the smallest slope of the
origin-weighted running integral in the reference estimate (the shoulder between the fast rise
and the creep), for every fraction, and fits γ₀ (1 − r/r_c)^s to those points. The time-scale
diagnostic (τ_F/τ_v) is reported with it.

Output: one JSON object per line (``"row"``: ``settings``, ``cutoff_check``, ``bi``, ``ibi``,
``fm``, ``gk``, ``ibi_at_7nm``), then the reproduce command; a PNG (matplotlib, Agg) of error
against wall time, ``--figure`` (default benchmarks/out/estimators.png; not committed).

Reproduce (one numba thread: the CPU is shared)::

    mzdpd run configs/star_melt.toml --out RUN --until md          # the MD (once)
    nice python benchmarks/estimators.py --run-dir RUN          # ~5 min: fractions 1/8 .. 1
    nice python benchmarks/estimators.py --run-dir RUN --quick  # ~1 min: 1/16, 1/8, 1/4
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numba
import numpy as np

from mzdpd.analysis import RadialDistribution, RDFSampler
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.estimators import (
    EstimatorWarning,
    IterativeBoltzmannInversion,
    PotentialTable,
    assemble_model,
    boltzmann_inversion,
    fit_friction,
    force_matching_from_h5md,
    friction_from_h5md,
    rdf_from_h5md,
    timescale_separation,
)
from mzdpd.model import WeightFriction

SQRT_2_PI = math.sqrt(2.0 / math.pi)


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--run-dir",
        type=Path,
        required=True,
        help="run folder holding md/cg.h5md of the star_melt scene; make it with: "
        "mzdpd run configs/star_melt.toml --out RUN --until md",
    )
    p.add_argument("--fractions", default=None, help="MD fractions (default 1/8,1/4,1/2,1)")
    p.add_argument("--cutoff", default="auto", help="CG cutoff r_c in nm, or auto (docstring)")
    p.add_argument("--kT", type=float, default=1.0, help="k_BT of the MD run, kJ/mol (1)")
    p.add_argument("--mass", type=float, default=None, help="bead mass, amu (from the file)")
    p.add_argument("--bin", type=float, default=0.1, help="RDF bin width, nm (0.1)")
    p.add_argument("--dt", type=float, default=0.1, help="CG time step, ps (0.1)")
    p.add_argument("--gamma", type=float, default=20.0, help="CG run friction, amu/ps (20)")
    p.add_argument("--cg-steps", type=int, default=20000, help="steps of a scoring CG run")
    p.add_argument("--ibi-steps", type=int, default=10000, help="production steps per IBI run")
    p.add_argument("--ibi-iterations", type=int, default=6, help="IBI iterations at most (6)")
    p.add_argument("--ibi-alpha", type=float, default=1.0, help="IBI damping alpha (1)")
    p.add_argument("--fm-knots", type=int, default=30)
    p.add_argument("--fm-rmin", type=float, default=2.0, help="FM spline start, nm (2)")
    p.add_argument("--gk-bins", type=int, default=7)
    p.add_argument("--gk-max-lag", type=int, default=20, help="GK lags in frames (20 = 1 ps)")
    p.add_argument("--no-rc7", action="store_true", help="skip the IBI run at r_c = 7 nm")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--quick", action="store_true", help="~2 minutes: shorter fractions and runs")
    p.add_argument("--figure", type=Path, default=Path("benchmarks/out/estimators.png"))
    p.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    args = p.parse_args(argv)
    if args.quick:
        args.fractions = args.fractions or "0.0625,0.125,0.25"
        args.cg_steps = min(args.cg_steps, 5000)
        args.ibi_steps = min(args.ibi_steps, 4000)
        args.ibi_iterations = min(args.ibi_iterations, 3)
        args.no_rc7 = True
    args.fractions = [float(x) for x in (args.fractions or "0.125,0.25,0.5,1").split(",")]
    return args


def emit(rows: list[dict[str, Any]], row: dict[str, Any]) -> None:
    rows.append(row)
    print(json.dumps(row, default=_json_default), flush=True)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray | np.generic):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x))


def r4(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(f"{x:.4g}")


# ---------------------------------------------------------------------------------------------
# The MD file
# ---------------------------------------------------------------------------------------------


@dataclass
class MDFile:
    path: Path
    n_frames: int
    n_beads: int
    box: np.ndarray
    mass: float
    pair_force_cutoff: float
    sample_dt: float

    def last_state(self, frames: int, kT: float, seed: int) -> State:
        """The last of the first ``frames`` frames, velocities from the file (or Maxwell)."""
        with h5py.File(self.path, "r") as f:
            g = f["particles/trajectory"]
            pos = g["position/value"][frames - 1]
            if "velocity/value" in g:
                vel = g["velocity/value"][frames - 1]
            else:
                rng = np.random.default_rng(seed)
                vel = rng.standard_normal(pos.shape) * math.sqrt(kT / self.mass)
        return State(pos, vel, self.box, np.zeros(self.n_beads, dtype=np.int64))


def open_md(md_dir: Path, mass: float | None) -> MDFile:
    path = md_dir / "cg.h5md"
    if not path.is_file():
        raise SystemExit(
            f"{path}: no CG trajectory; make the run folder with: mzdpd run "
            f"configs/star_melt.toml --out {md_dir.parent} --until md"
        )
    with h5py.File(path, "r") as f:
        g = f["particles/trajectory"]
        n_frames, n_beads = g["position/value"].shape[:2]
        edges = g["box/edges"]
        box = np.asarray(edges["value"][0] if isinstance(edges, h5py.Group) else edges[()])
        file_mass = float(np.mean(g["mass"][()])) if "mass" in g else None
        times = g["position/time"][:2]
        d = f["pair_forces/distance"][: int(f["pair_forces/offset"][min(200, n_frames)])]
    if mass is None:
        if file_mass is None:
            raise SystemExit(f"{path}: no particles/trajectory/mass; give --mass")
        mass = file_mass
    rc_pf = math.ceil(float(d.max()) * 100.0) / 100.0
    return MDFile(path, int(n_frames), int(n_beads), box, mass, rc_pf, float(times[1] - times[0]))


def auto_cutoff(r: np.ndarray, g: np.ndarray) -> float:
    """First upward crossing of g = 1 after the first minimum beyond the main peak."""
    k = int(np.argmax(g))
    below = np.flatnonzero(g[k:] < 1.0)
    if below.size == 0:
        raise SystemExit("g(r) never falls below 1 after its peak: give --cutoff")
    k1 = k + int(below[0])
    above = np.flatnonzero(g[k1:] >= 1.0)
    if above.size == 0:
        raise SystemExit("g(r) does not come back to 1 within r_max: give --cutoff")
    k2 = k1 + int(above[0])
    x = r[k2 - 1] + (1.0 - g[k2 - 1]) * (r[k2] - r[k2 - 1]) / (g[k2] - g[k2 - 1])
    return round(float(x), 2)


def interp_with_error(
    r: np.ndarray, y: np.ndarray, ye: np.ndarray, x: float
) -> tuple[float, float]:
    return float(np.interp(x, r, y)), float(np.interp(x, r, ye))


# ---------------------------------------------------------------------------------------------
# Scoring
# ---------------------------------------------------------------------------------------------


def rdf_error(
    g: np.ndarray, ge: np.ndarray, g_md: np.ndarray, ge_md: np.ndarray, mask: np.ndarray
) -> tuple[float, float]:
    """(ε, noise) over the bins of ``mask`` (module docstring)."""
    norm = float(np.sum(g_md[mask]))
    eps = float(np.sum(np.abs(g[mask] - g_md[mask]))) / norm
    noise = SQRT_2_PI * float(np.sum(np.hypot(ge[mask], ge_md[mask]))) / norm
    return eps, noise


def cg_rdf(
    table: PotentialTable,
    state: State,
    args: argparse.Namespace,
    md: MDFile,
    r_max: float,
    n_bins: int,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """g(r) of a CG run with ``table`` from ``state``: 1000 steps to settle, then
    ``--cg-steps`` steps sampling every 10."""
    model = assemble_model(table, md.mass, bead_types="A", friction=WeightFriction(args.gamma))
    engine = DPDEngine(model, integrator="shardlow", dt=args.dt, kT=args.kT, seed=args.seed)
    start = time.perf_counter()
    state = engine.run(state, 1000, thermo_interval=100).state
    rdf = RadialDistribution(1, r_max, n_bins)
    run = engine.run(state, args.cg_steps, thermo_interval=10, samplers=[RDFSampler(rdf, 10)])
    res = rdf.result(5)
    info = {
        "cg_run_s": time.perf_counter() - start,
        "cg_kT": float(np.mean(run.thermo.kT_kinetic[1:])),
        "cg_pressure": float(np.mean(run.thermo.pressure[1:])),
    }
    return np.array(res.g[0, 0]), np.array(res.g_error[0, 0]), info


# ---------------------------------------------------------------------------------------------
# Friction
# ---------------------------------------------------------------------------------------------


def shoulder_lag(result: Any) -> int:
    """Lag of the smallest slope of the origin-weighted running γ∥ + γ⊥ integral (K >= 1)."""
    n = np.asarray(result.n_origins, dtype=np.float64)
    total = result.running_parallel + result.running_perpendicular
    ok = (n > 0) & np.all(np.isfinite(total), axis=0)
    mean = (total[:, ok] * n[ok]).sum(1) / n[ok].sum()
    slope = np.diff(mean)[1:]  # slope[j] = I(j + 2) − I(j + 1)
    return int(np.argmin(slope)) + 1


def friction_at(result: Any, lag: int, cutoff: float) -> dict[str, Any]:
    """γ(r) at ``lag``, its origin-weighted mean with error, and a weight-form fit."""
    n = np.asarray(result.n_origins, dtype=np.float64)
    out: dict[str, Any] = {"tau_star_ps": lag * result.sample_dt}
    for name in ("parallel", "perpendicular"):
        g = np.asarray(getattr(result, f"running_{name}")[lag])
        ge = np.asarray(getattr(result, f"running_{name}_error")[lag])
        ok = (n > 0) & np.isfinite(g) & np.isfinite(ge) & (ge > 0) & (g > 0)
        w = n[ok] / n[ok].sum()
        mean = float(np.sum(w * g[ok]))
        err = float(np.sqrt(np.sum((w * ge[ok]) ** 2)))
        key = f"friction_{name}"
        out[f"{key}"] = mean
        out[f"{key}_error"] = err
        # the same average at the last lag: how far the slow creep takes the running integral
        g_end = np.asarray(getattr(result, f"running_{name}")[-1])
        end_ok = ok & np.isfinite(g_end)
        out[f"{key}_at_max_lag"] = float(np.sum(n[end_ok] * g_end[end_ok]) / n[end_ok].sum())
        out[f"{key}_r"] = [r4(x) for x in np.where(ok, g, np.nan)]
        out[f"{key}_r_error"] = [r4(x) for x in np.where(ok, ge, np.nan)]
        if ok.sum() >= 2:
            fit = fit_friction(np.asarray(result.r_mean)[ok], g[ok], ge[ok], cutoff)
            out[f"fit_{key}"] = {
                "gamma0": r4(fit.gamma0),
                "gamma0_error": r4(fit.gamma0_error),
                "exponent": r4(fit.exponent),
                "exponent_error": r4(fit.exponent_error),
                "chi2_reduced": r4(fit.chi2_reduced),
            }
    out["bins_plateau_par"] = int(np.count_nonzero(result.reached_plateau_parallel))
    out["bins_plateau_perp"] = int(np.count_nonzero(result.reached_plateau_perpendicular))
    out["gk_warnings"] = len(result.warnings)
    return out


# ---------------------------------------------------------------------------------------------
# The benchmark
# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    warnings.simplefilter("ignore", EstimatorWarning)  # the rows carry what matters
    md = open_md(args.run_dir / "md", args.mass)
    rows: list[dict[str, Any]] = []
    r_max = math.floor((0.5 * float(md.box.min()) - 1e-6) / args.bin) * args.bin
    n_bins = round(r_max / args.bin)
    command = " ".join(["nice", sys.executable, *sys.argv])
    emit(
        rows,
        {
            "row": "settings",
            "file": md.path,
            "frames": md.n_frames,
            "sample_dt_ps": r4(md.sample_dt),
            "beads": md.n_beads,
            "box_nm": md.box,
            "mass_amu": md.mass,
            "kT": args.kT,
            "r_max_nm": r4(r_max),
            "bins": n_bins,
            "fractions": args.fractions,
            "cg_dt_ps": args.dt,
            "cg_gamma": args.gamma,
            "cg_steps": args.cg_steps,
            "ibi_steps": args.ibi_steps,
            "ibi_iterations": args.ibi_iterations,
            "numba_threads": numba.get_num_threads(),
        },
    )

    # reference RDF of every frame, and the cutoff
    t0 = time.perf_counter()
    ref = rdf_from_h5md(md.path, r_max, n_bins)
    ref_s = time.perf_counter() - t0
    r, g_md, ge_md = np.array(ref.r), np.array(ref.g[0, 0]), np.array(ref.g_error[0, 0])
    rc = auto_cutoff(r, g_md) if args.cutoff == "auto" else float(args.cutoff)
    bi_ref = boltzmann_inversion(r, g_md, ge_md, args.kT, cutoff=rc)
    g_rc, ge_rc = interp_with_error(r, g_md, ge_md, rc)
    g_7, ge_7 = interp_with_error(r, g_md, ge_md, 7.0)
    gk_cutoff = min(rc, md.pair_force_cutoff)
    emit(
        rows,
        {
            "row": "cutoff_check",
            "r_c": rc,
            "rule": "auto: first upward crossing of g = 1 after the first minimum"
            if args.cutoff == "auto"
            else "given",
            "g_at_rc": r4(g_rc),
            "g_at_rc_error": r4(ge_rc),
            "g_at_7nm": r4(g_7),
            "g_at_7nm_error": r4(ge_7),
            "bi_check_mean_4_bins": r4(bi_ref.g_at_cutoff),
            "bi_check_error": r4(bi_ref.g_at_cutoff_error),
            "bi_check_passed": not any("near the cutoff" in w for w in bi_ref.warnings),
            "g_max_beyond_rc": r4(float(np.max(np.abs(g_md[r > rc] - 1.0)))),
            "pair_force_cutoff": md.pair_force_cutoff,
            "gk_cutoff": gk_cutoff,
            "reference_rdf_s": r4(ref_s),
        },
    )
    mask = r < rc

    # the reference friction: all frames, or the largest fraction with --quick
    gk_ref_fraction = 1.0 if not args.quick else max(args.fractions)
    gk_opts = dict(n_bins=args.gk_bins, max_lag=args.gk_max_lag, warn=False, n_blocks=8)

    def gk_estimate(n_frames: int) -> tuple[Any, float]:
        t = time.perf_counter()
        res = friction_from_h5md(md.path, gk_cutoff, args.kT, frames=slice(0, n_frames), **gk_opts)
        return res, time.perf_counter() - t

    gk_cache: dict[int, tuple[Any, float]] = {}
    n_ref = max(1, round(gk_ref_fraction * md.n_frames))
    gk_cache[n_ref] = gk_estimate(n_ref)
    lag = shoulder_lag(gk_cache[n_ref][0])
    gk_reference = friction_at(gk_cache[n_ref][0], lag, gk_cutoff)

    for frac in args.fractions:
        n = max(10, round(frac * md.n_frames))
        state = md.last_state(n, args.kT, args.seed)
        base = {"fraction": frac, "frames": n, "md_ps": r4(n * md.sample_dt)}

        # BI
        t = time.perf_counter()
        rdf = rdf_from_h5md(md.path, r_max, n_bins, frames=slice(0, n))
        rdf_s = time.perf_counter() - t
        g_f, ge_f = np.array(rdf.g[0, 0]), np.array(rdf.g_error[0, 0])
        t = time.perf_counter()
        bi = boltzmann_inversion(r, g_f, ge_f, args.kT, cutoff=rc)
        bi_s = rdf_s + time.perf_counter() - t
        g_cg, ge_cg, info = cg_rdf(bi, state, args, md, r_max, n_bins)
        eps, noise = rdf_error(g_cg, ge_cg, g_md, ge_md, mask)
        target_eps, _ = rdf_error(g_f, ge_f, g_md, ge_md, mask)
        emit(
            rows,
            {
                "row": "bi",
                **base,
                "wall_s": r4(bi_s),
                "rdf_error": r4(eps),
                "rdf_error_noise": r4(noise),
                "target_vs_full_error": r4(target_eps),
                **{k: r4(v) for k, v in info.items()},
            },
        )

        # IBI from BI of the same RDF
        t = time.perf_counter()
        ibi = IterativeBoltzmannInversion(
            r,
            g_f,
            ge_f,
            args.kT,
            rc,
            mass=md.mass,
            friction=WeightFriction(args.gamma),
            alpha=args.ibi_alpha,
            max_iterations=args.ibi_iterations,
            dt=args.dt,
            equilibration_steps=1000,
            production_steps=args.ibi_steps,
            rdf_interval=10,
            seed=args.seed,
        )
        result = ibi.run(state)
        ibi_s = rdf_s + time.perf_counter() - t
        best = result.best
        eps, noise = rdf_error(best.rdf_g, best.rdf_error, g_md, ge_md, mask)
        emit(
            rows,
            {
                "row": "ibi",
                **base,
                "wall_s": r4(ibi_s),
                "rdf_error": r4(eps),
                "rdf_error_noise": r4(noise),
                "iterations": len(result.iterations),
                "best_iteration": result.best_index,
                "status": result.status,
                "own_errors": [r4(e) for e in result.errors],
                "own_noise": r4(best.error_noise),
                "cg_pressure": r4(best.pressure),
            },
        )

        # FM
        t = time.perf_counter()
        fm = force_matching_from_h5md(
            md.path, rc, args.fm_knots, r_min=args.fm_rmin, frames=slice(0, n)
        )
        fm_s = time.perf_counter() - t
        table = fm.pairs[0].table
        g_cg, ge_cg, info = cg_rdf(table, state, args, md, r_max, n_bins)
        eps, noise = rdf_error(g_cg, ge_cg, g_md, ge_md, mask)
        emit(
            rows,
            {
                "row": "fm",
                **base,
                "wall_s": r4(fm_s),
                "rdf_error": r4(eps),
                "rdf_error_noise": r4(noise),
                "valid_from_nm": r4(table.valid_from),
                "residual_rms": r4(fm.residual_rms),
                "force_rms": r4(fm.force_rms),
                **{k: r4(v) for k, v in info.items()},
            },
        )

        # GK
        if n not in gk_cache:
            gk_cache[n] = gk_estimate(n)
        res, gk_s = gk_cache[n]
        at = friction_at(res, lag, gk_cutoff)
        ts = timescale_separation(md.path, frames=slice(0, min(n, 8000)), max_lag=200, warn=False)
        row = {"row": "gk", **base, "wall_s": r4(gk_s)}
        for key in ("friction_parallel", "friction_perpendicular"):
            value, err = at[f"{key}"], at[f"{key}_error"]
            reference = gk_reference[f"{key}"]
            row[f"{key}"] = r4(value)
            row[f"{key}_error"] = r4(err)
            row[f"{key}_rel_error"] = r4(err / value)
            row[f"{key}_rel_diff_to_reference"] = r4(value / reference - 1.0)
        row.update(
            {
                "tau_star_ps": r4(at["tau_star_ps"]),
                "reference_fraction": gk_ref_fraction,
                "tau_force_ps": r4(ts.tau_force),
                "tau_velocity_ps": r4(ts.tau_velocity),
                "separation_ratio": r4(ts.ratio),
                "markovian_justified": ts.separated,
                "max_lag_ps": r4(args.gk_max_lag * md.sample_dt),
                "friction_parallel_at_max_lag": r4(at["friction_parallel_at_max_lag"]),
                "friction_perpendicular_at_max_lag": r4(at["friction_perpendicular_at_max_lag"]),
                **{k: v for k, v in at.items() if k.startswith(("fit_", "bins_", "gk_"))},
                "friction_parallel_r": at["friction_parallel_r"],
                "friction_perpendicular_r": at["friction_perpendicular_r"],
                "r_nm": [r4(x) for x in res.r],
            }
        )
        emit(rows, row)

    if not args.no_rc7:
        # docs/design.md §5: a cutoff inside the structure (7 nm, where g = 0.85) stalls IBI
        t = time.perf_counter()
        ibi = IterativeBoltzmannInversion(
            r,
            g_md,
            ge_md,
            args.kT,
            7.0,
            mass=md.mass,
            friction=WeightFriction(args.gamma),
            alpha=args.ibi_alpha,
            max_iterations=args.ibi_iterations,
            dt=args.dt,
            equilibration_steps=1000,
            production_steps=args.ibi_steps,
            seed=args.seed,
        )
        result = ibi.run(md.last_state(md.n_frames, args.kT, args.seed))
        best = result.best
        m7 = r < 7.0
        eps, noise = rdf_error(best.rdf_g, best.rdf_error, g_md, ge_md, m7)
        emit(
            rows,
            {
                "row": "ibi_at_7nm",
                "fraction": 1.0,
                "r_c": 7.0,
                "wall_s": r4(time.perf_counter() - t + ref_s),
                "rdf_error": r4(eps),
                "rdf_error_noise": r4(noise),
                "status": result.status,
                "own_errors": [r4(e) for e in result.errors],
                "own_noise": r4(best.error_noise),
            },
        )

    figure(rows, args.figure)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text("\n".join(json.dumps(x, default=_json_default) for x in rows) + "\n")
    print(f"# reproduce: {command}")
    print(f"# figure: {args.figure}")


def figure(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    styles = {"bi": ("BI", "o-"), "ibi": ("IBI", "s-"), "fm": ("FM", "^-")}
    for key, (label, style) in styles.items():
        sel = [x for x in rows if x["row"] == key]
        if not sel:
            continue
        wall = [x["wall_s"] for x in sel]
        err = [x["rdf_error"] for x in sel]
        line = ax1.plot(wall, err, style, label=label)[0]
        for x in sel:
            ax1.annotate(
                f"{x['fraction']:g}",
                (x["wall_s"], x["rdf_error"]),
                textcoords="offset points",
                xytext=(4, 3),
                fontsize=7,
                color=line.get_color(),
            )
    noise = [x["rdf_error_noise"] for x in rows if x["row"] in styles and x["rdf_error_noise"]]
    if noise:
        ax1.axhline(float(np.median(noise)), color="grey", ls=":", label="noise of the error")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel("estimator wall time (s)")
    ax1.set_ylabel(r"RDF error $\int|g_{CG}-g_{MD}|\,dr / \int g_{MD}\,dr$ on $[0, r_c]$")
    ax1.set_title("potentials (label: fraction of the MD frames)")
    ax1.legend()
    gk = [x for x in rows if x["row"] == "gk"]
    if gk:
        wall = [x["wall_s"] for x in gk]
        for key, sym in (("friction_parallel", r"\parallel"), ("friction_perpendicular", r"\perp")):
            ax2.plot(
                wall,
                [x[f"{key}_rel_error"] for x in gk],
                "o-",
                label=rf"$\gamma_{sym}$ relative block error",
            )
            diff = [abs(x[f"{key}_rel_diff_to_reference"] or 0.0) for x in gk]
            keep = [(w, d) for w, d in zip(wall, diff, strict=True) if d > 0]
            if keep:
                ax2.plot(
                    *zip(*keep, strict=True),
                    "x--",
                    label=rf"$|\gamma_{sym}/\gamma_{sym}^{{ref}} - 1|$",
                )
        ax2.set_xscale("log")
        ax2.set_yscale("log")
        ax2.set_xlabel("Green–Kubo wall time (s)")
        ax2.set_ylabel("relative error of the pair-averaged friction")
        ax2.set_title(rf"friction at $\tau^* = {gk[0]['tau_star_ps']:g}$ ps")
        ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(FormatStrFormatter(""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()

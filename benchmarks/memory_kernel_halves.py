"""The first-principles memory kernel's own noise: the friction stage's kernel fit on each half
of one MD (issue 15; docs/design.md §11.1, §11.4).

Fits the pair memory kernel exactly as the ``friction`` stage of a run does (its scene's
``estimate.friction`` settings: bins, max_lag_ps, fit_max_lag_ps, modes, plateau; the MD's
k_BT) on the first and the second half of the run's CG frames, and prints per half the modes
τ_k, χ²/dof and the Markovian limit Σ_bins Σ_k a_k τ_k (∥ and ⊥) against the Green–Kubo
plateau, with the whole run's (its friction stage's summary) beside. The halves' difference
/ 2 estimates the whole run's kernel noise (each half has twice the variance of the whole).

Reproduce (a star_melt_small_long run; a few minutes per half):
    nice -n 19 env NUMBA_NUM_THREADS=1 python benchmarks/memory_kernel_halves.py RUN
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mzdpd.config import load_scene
from mzdpd.config.schema import AUTO_MEMORY_MODES
from mzdpd.estimators.memory_kernel import PairMemoryKernel
from mzdpd.pipeline.stages.estimate import memory_summary


def fit_summary(result) -> dict:
    s = memory_summary(result)
    fit = result.fit
    s["sum_a_tau_parallel"] = float(np.nansum(fit.markovian_parallel))
    s["sum_a_tau_perpendicular"] = float(np.nansum(fit.markovian_perpendicular))
    return s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a run folder (md/, friction/, its scene TOML)")
    parser.add_argument("--scene", type=Path, default=None, help="default: RUN.toml")
    parser.add_argument("--frames", type=int, default=None, help="use the first N frames only")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    scene = load_scene(args.scene or args.run.with_suffix(".toml"))
    fr = scene.estimate.friction
    sp = json.loads((args.run / "md" / "state_point.json").read_text())
    dt = float(sp["cg_sample_dt"])
    max_lag = max(2, round(fr.max_lag_ps / dt))
    fit_max_lag = None
    if fr.fit_max_lag_ps is not None:
        fit_max_lag = min(max_lag, max(1, round(fr.fit_max_lag_ps / dt)))
    estimator = PairMemoryKernel(
        scene.estimate.cutoff,
        fr.bins,
        sp["kT"],
        max_lag,
        max_modes=AUTO_MEMORY_MODES if fr.modes == "auto" else int(fr.modes),
        fit_max_lag=fit_max_lag,
        plateau=fr.plateau,
    )
    h5md = args.run / "md" / "cg.h5md"
    import h5py

    with h5py.File(h5md, "r") as f:
        n = int(f["pair_forces/step"].shape[0])
    n = min(n, args.frames or n)
    out = {}
    whole = json.loads((args.run / "friction" / "manifest.json").read_text())
    out["whole"] = whole.get("summary", {}).get("memory")
    for name, frames in (("first half", slice(0, n // 2)), ("second half", slice(n // 2, n))):
        out[name] = fit_summary(estimator.compute(h5md, frames=frames))
    for name, s in out.items():
        if not s:
            continue
        lim = s["markovian_limit"]
        print(
            f"{name}: {s['n_modes']} modes, tau "
            + ", ".join(f"{t:.4f}" for t in s["relaxation_times_ps"])
            + f" ps, chi2/dof {s['chi2_reduced']:.3g}; sum a tau / GK plateau: parallel "
            f"{lim['parallel'].get('sum_a_tau_over_plateau', float('nan')):.3f}, perpendicular "
            f"{lim['perpendicular'].get('sum_a_tau_over_plateau', float('nan')):.3f}"
            + (
                f"; sum_bins sum a tau: parallel {s['sum_a_tau_parallel']:.2f}, perpendicular "
                f"{s['sum_a_tau_perpendicular']:.2f} amu/ps"
                if "sum_a_tau_parallel" in s
                else ""
            )
        )
    a, b = out["first half"], out["second half"]
    for which in ("parallel", "perpendicular"):
        x, y = a[f"sum_a_tau_{which}"], b[f"sum_a_tau_{which}"]
        print(
            f"sum a tau {which}: halves differ by {abs(x - y) / (0.5 * (x + y)):.3f} (relative): "
            f"the whole run's kernel integral is known to about {abs(x - y) / (x + y):.3f}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()

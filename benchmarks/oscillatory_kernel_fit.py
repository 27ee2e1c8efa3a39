"""The pair memory kernel of a mapped trajectory fitted with and without oscillatory modes
(issue 15): χ²/dof, the modes chosen and every candidate's χ²/dof, the fit time.

    python benchmarks/oscillatory_kernel_fit.py RUN/md/cg.h5md [--cutoff 4.7] [--bins 10]
        [--max-lag-ps 1.0] [--max-modes 4] [--kT 1.0]

The mapped trajectory must store pair forces at every CG frame (md.cg_interval small enough to
resolve the kernel: star_melt_small with md.cg_interval = 2, Δt_s = 0.01 ps). Prints one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import h5py
import numpy as np

from mzdpd.estimators.memory_kernel import PairMemoryKernel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("h5md")
    parser.add_argument("--cutoff", type=float, default=4.7)
    parser.add_argument("--bins", type=int, default=10)
    parser.add_argument("--max-lag-ps", type=float, default=1.0)
    parser.add_argument("--max-modes", type=int, default=4)
    parser.add_argument("--kT", type=float, default=1.0)
    args = parser.parse_args()
    with h5py.File(args.h5md, "r") as f:
        t = f["pair_forces/time"][:2]
    dt = float(t[1] - t[0])
    max_lag = round(args.max_lag_ps / dt)
    out = {"h5md": args.h5md, "sample_dt_ps": dt, "max_lag": max_lag}
    for oscillatory in (False, True):
        estimator = PairMemoryKernel(
            args.cutoff, args.bins, args.kT, max_lag, max_modes=args.max_modes,
            oscillatory=oscillatory,
        )  # fmt: skip
        start = time.perf_counter()
        res = _compute(estimator, args.h5md)
        fit = res.fit
        out["oscillatory" if oscillatory else "exponential"] = {
            "fit_seconds": round(time.perf_counter() - start, 1),
            "n_modes": fit.n_modes,
            "n_oscillatory": fit.n_oscillatory,
            "chi2_reduced": fit.chi2_reduced,
            "tau_ps": fit.tau.tolist(),
            "tau_error_ps": fit.tau_error.tolist(),
            "frequency_rad_per_ps": fit.frequency.tolist(),
            "frequency_error": fit.frequency_error.tolist(),
            "candidates": [
                {"n_modes": int(n), "n_oscillatory": int(o), "chi2_reduced": float(c)}
                for n, o, c in zip(
                    fit.candidate_modes,
                    fit.candidate_oscillatory,
                    fit.candidate_chi2_reduced,
                    strict=True,
                )
            ],
            "markovian_parallel": fit.markovian_parallel.tolist(),
            "friction_parallel_plateau": res.friction_parallel.tolist(),
            "warnings": list(res.warnings),
        }
        if not oscillatory:
            out["tau_force_ps"] = res.tau_force
            n = res.n_origins
            pooled = np.nansum(res.kernel_parallel * n, 1) / n.sum()
            out["pooled_kernel_parallel_min_over_K0"] = float(pooled.min() / pooled[0])
    print(json.dumps(out, indent=1))


def _compute(estimator: PairMemoryKernel, path: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimator.compute(path, warn=False)


if __name__ == "__main__":
    main()

"""Cost of the engine's MSD/VACF sampling against its stepping (issue #16 item 2).

Runs the CG model of a finished run folder (``model/model.h5``, started from the last frame of
``md/cg.h5md``) with the star_melt_small ``[dpd]`` settings by default (shardlow, Δt = 0.02 ps,
MSD and VACF every 5 steps over 400 lags), in one process, three ways:

* ``plain``: no samplers (the stepping alone);
* ``empty``: a sampler that does nothing, every ``interval`` steps (what breaking the compiled
  loop at each sample costs by itself);
* ``correlation``: the MSD and VACF samplers the ``dpd`` stage builds (sampled inside the
  compiled loop where the engine can, issue #16);
* ``correlation_python``: the same sampler called from Python at each sample (as before the
  compiled sampling: a wrapper without its compiled slots);
* ``all`` / ``all_python``: the MSD/VACF and the RDF (every ``--rdf-interval`` steps, 100
  bins to 0.49 of the box edge, the ``dpd`` stage's defaults), compiled / from Python.

Each is timed ``repeats`` times (best kept: the machine may be shared), after a warm-up run that
loads the kernels. Sampling cost of a mode = (t_mode − t_plain) / t_plain. Runs whichever
``mzdpd`` is importable, so the linear correlator of an older tree can be timed with PYTHONPATH.

Without ``--run-dir`` it builds a star_melt_small-like model of its own: 32 beads of 25 amu in
a cubic box of 9.81 nm (800 monomers at ρσ³ = 0.85), a soft Groot–Warren repulsion
(a = 2 kJ mol⁻¹ nm⁻¹) and weight-function friction (γ = 25 amu/ps) to the cutoff 4.7 nm.

Reproduce (after ``mzdpd run configs/star_melt_small.toml --out RUN --until model``):
    nice -n 10 python benchmarks/sampling_cost.py --run-dir RUN --threads 1
    nice -n 10 python benchmarks/sampling_cost.py --run-dir RUN --threads 2 --dt 0.08
    python benchmarks/sampling_cost.py --threads 1            # the model of its own
    python benchmarks/sampling_cost.py --linear-lags 0        # every lag exactly (linear)
"""

from __future__ import annotations

import argparse
import inspect
import json
import time
from pathlib import Path

import numba


class _FromPython:
    """A sampler without its compiled slots: the engine calls it from Python."""

    def __init__(self, inner) -> None:
        self.inner, self.interval = inner, inner.interval

    def sample(self, state) -> None:
        self.inner.sample(state)


def _rdf_sampler(n_types: int, box, interval: int):
    from mzdpd.analysis import RadialDistribution, RDFSampler

    return RDFSampler(RadialDistribution(n_types, 0.49 * float(min(box)), 100), interval)


class _Empty:
    def __init__(self, interval: int) -> None:
        self.interval = interval

    def sample(self, state) -> None:
        pass


def _correlation_sampler(n: int, types, lags: int, interval: int, dt: float):
    from mzdpd.analysis import (
        CorrelationSampler,
        MeanSquaredDisplacement,
        VelocityAutocorrelation,
    )

    kwargs = {"types": types}
    if "linear_lags" in inspect.signature(MeanSquaredDisplacement).parameters:
        kwargs["linear_lags"] = ARGS.linear_lags or None
    msd = MeanSquaredDisplacement(n, lags, interval * dt, **kwargs)
    vacf = VelocityAutocorrelation(n, lags, interval * dt, **kwargs)
    return CorrelationSampler(msd, vacf, interval)


def _own_model():
    """32 star-like beads: the size, box, cutoff and mass of star_melt_small's CG model."""
    from mzdpd.dpd.engine import State
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    model = CGModel(
        ("S",),
        (25.0,),
        (PairInteraction("S", "S", 4.7, GrootWarrenForce(2.0), WeightFriction(25.0)),),
    )
    box = (800 / 0.85) ** (1.0 / 3.0)
    return model, State.random(model, [32], box, 1.0, 1)


def main() -> None:
    global ARGS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--run-dir",
        type=Path,
        default=None,
        help="run folder with model/model.h5 and md/ (or map/) cg.h5md; make it with: "
        "mzdpd run configs/star_melt_small.toml --out RUN --until model (default: a "
        "star_melt_small-like model the benchmark builds)",
    )
    parser.add_argument("--integrator", default="shardlow")
    parser.add_argument("--dt", type=float, default=0.02)
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--interval", type=int, default=5)
    parser.add_argument("--rdf-interval", type=int, default=10)
    parser.add_argument("--lags", type=int, default=400)
    parser.add_argument(
        "--linear-lags", type=int, default=32, help="0: every lag exactly (the linear correlator)"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    ARGS = args = parser.parse_args()

    from mzdpd.dpd.engine import DPDEngine
    from mzdpd.dpd.initial_state import state_from_h5md
    from mzdpd.model import CGModel

    numba.set_num_threads(args.threads)
    if args.run_dir is None:
        model, start = _own_model()
    else:
        model_file = args.run_dir / "model" / "model.h5"
        candidates = (args.run_dir / "md" / "cg.h5md", args.run_dir / "map" / "cg.h5md")
        trajectory = next((p for p in candidates if p.is_file()), None)
        if not model_file.is_file() or trajectory is None:
            raise SystemExit(
                f"{args.run_dir}: no model/model.h5 or md/cg.h5md; make the run folder with: "
                f"mzdpd run configs/star_melt_small.toml --out {args.run_dir} --until model"
            )
        model = CGModel.load(model_file)
        start = state_from_h5md(trajectory, group="trajectory", wrap=True)
    engine = DPDEngine(model, integrator=args.integrator, dt=args.dt, kT=1.0, seed=2026)
    start = engine.run(start, 200).state

    def timed(make_samplers) -> tuple[float, float]:
        best_wall = best_cpu = float("inf")
        for _ in range(args.repeats):
            samplers = make_samplers()
            cpu0, wall0 = time.process_time(), time.perf_counter()
            engine.run(start, args.steps, thermo_interval=20, samplers=samplers)
            best_wall = min(best_wall, time.perf_counter() - wall0)
            best_cpu = min(best_cpu, time.process_time() - cpu0)
        return best_wall, best_cpu

    n = start.n_particles
    n_types = len(model.bead_types)

    def correlation():
        return _correlation_sampler(n, start.types, args.lags, args.interval, args.dt)

    def rdf():
        return _rdf_sampler(n_types, start.box, args.rdf_interval)

    modes = {
        "plain": list,
        "empty": lambda: [_Empty(args.interval)],
        "correlation": lambda: [correlation()],
        "correlation_python": lambda: [_FromPython(correlation())],
        "all": lambda: [correlation(), rdf()],
        "all_python": lambda: [_FromPython(correlation()), _FromPython(rdf())],
    }
    # load every kernel before timing
    for make in modes.values():
        engine.run(start, 2 * args.interval, samplers=make())
    results = {name: timed(make) for name, make in modes.items()}
    plain_wall, plain_cpu = results["plain"]
    row = {
        "model": str(args.run_dir) if args.run_dir is not None else "own (star_melt_small-like)",
        "n_particles": n,
        "threads": numba.get_num_threads(),
        "steps": args.steps,
        "interval": args.interval,
        "lags": args.lags,
        "linear_lags": args.linear_lags,
        **{f"{k}_us_per_step": round(v[0] / args.steps * 1e6, 2) for k, v in results.items()},
        **{f"{k}_cpu_us_per_step": round(v[1] / args.steps * 1e6, 2) for k, v in results.items()},
        "rdf_interval": args.rdf_interval,
        "integrator": args.integrator,
        "dt": args.dt,
        "loop_break_cost": round(results["empty"][0] / plain_wall - 1.0, 4),
        **{
            f"sampling_cost_{k}": round(results[k][0] / plain_wall - 1.0, 4)
            for k in ("correlation", "correlation_python", "all", "all_python")
        },
        **{
            f"sampling_cost_cpu_{k}": round(results[k][1] / plain_cpu - 1.0, 4)
            for k in ("correlation", "correlation_python", "all", "all_python")
        },
    }
    print(json.dumps(row), flush=True)


ARGS: argparse.Namespace


if __name__ == "__main__":
    main()

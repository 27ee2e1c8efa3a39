"""Stability map of the DPD integrators (issue #6): the largest stable time step and the
temperature error against the friction γ and the conservative stiffness a.

The Groot–Warren fluid (ρ = 3, r_c = 1, k_BT = 1, m = 1, reduced units: nm, ps, amu,
kJ/mol), for ``vv`` and ``shardlow``, γ from 0 to 10⁴ amu/ps and a from 0 to 10³ kJ/(mol nm).
Each (integrator, γ, a) runs the time steps of ``--dts`` from the smallest up, each from the
same equilibrated-at-small-Δt start; a step is *stable* when the run ends without the engine
stopping it (NaN, runaway temperature, a particle jumping more than a cell) and ⟨k_BT⟩ is
within 10 % of k_BT. The row gives the largest stable Δt and |⟨k_BT⟩/k_BT − 1| there and at
every step. γ = 0 is run with ``nve`` (no thermostat): its criterion is the energy drift
|E(end) − E(start)|/N ≤ 0.1 k_BT over the run instead (reported in the same column).

Prints one JSON object per row and writes a figure (``--figure``).

Reproduce:
    python benchmarks/stability.py                       # N = 1500, 400 steps per run
    python benchmarks/stability.py --quick               # fewer points
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--box", type=float, default=8.0, help="box edge, nm (ρ = 3)")
    parser.add_argument("--steps", type=int, default=400, help="production steps per run")
    parser.add_argument(
        "--dts", type=float, nargs="+", default=[0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32]
    )
    parser.add_argument(
        "--gammas", type=float, nargs="+", default=[0.0, 1.0, 4.5, 45.0, 450.0, 4500.0, 1.0e4]
    )
    parser.add_argument("--stiffness", type=float, nargs="+", default=[0.0, 25.0, 100.0, 1000.0])
    parser.add_argument("--figure", type=Path, default=Path("benchmarks/out/stability.png"))
    parser.add_argument("--quick", action="store_true", help="3 frictions, 3 stiffnesses")
    args = parser.parse_args()
    if args.quick:
        args.gammas, args.stiffness = [0.0, 45.0, 4500.0], [0.0, 25.0, 1000.0]

    import numpy as np

    from mzdpd.dpd.engine import DPDEngine, SimulationBlowUp
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    print(json.dumps({"benchmark": "stability", "command": " ".join([sys.executable, *sys.argv])}))
    n = round(3.0 * args.box**3)
    rows = []
    started = time.perf_counter()
    for integrator in ("vv", "shardlow"):
        for gamma in args.gammas:
            if gamma == 0 and integrator != "vv":
                continue  # no friction: one nve run serves both maps
            for a in args.stiffness:
                friction = WeightFriction(gamma) if gamma > 0 else None
                conservative = GrootWarrenForce(a) if a > 0 else None
                pair = PairInteraction("A", "A", 1.0, conservative, friction, None)
                model = CGModel(("A",), (1.0,), (pair,), ())
                kind = integrator if gamma > 0 else "nve"
                start = _relaxed_start(n, args.box, a)
                per_dt = {}
                largest = None
                for dt in sorted(args.dts):
                    engine = DPDEngine(model, integrator=kind, dt=dt, kT=1.0, seed=5)
                    try:
                        result = engine.run(start, args.steps, thermo_interval=10)
                    except SimulationBlowUp as exc:
                        per_dt[dt] = {"status": "blew up", "message": str(exc)[:120]}
                        break
                    th = result.thermo
                    kt = float(np.mean(th.kT_kinetic[len(th.step) // 2 :]))
                    if kind == "nve":
                        # no thermostat: the criterion is the energy drift per particle
                        energy = th.potential_energy + 1.5 * n * th.kT_kinetic
                        error = abs(float(energy[-1] - energy[0])) / n
                    else:
                        error = abs(kt - 1.0)
                    ok = error <= 0.10 and np.isfinite(kt)
                    per_dt[dt] = {"status": "ok" if ok else "hot", "kT_error": error}
                    if not ok:
                        break
                    largest = dt
                row = {
                    "integrator": kind if gamma == 0 else integrator,
                    "friction_parallel": gamma,
                    "a": a,
                    "friction_parallel_dt_over_m_at_largest": None
                    if largest is None
                    else gamma * largest,
                    "largest_stable_dt": largest,
                    "kT_error_at_largest": None if largest is None else per_dt[largest]["kT_error"],
                    "runs": {str(k): v for k, v in per_dt.items()},
                }
                rows.append(row)
                print(json.dumps(row))
    print(json.dumps({"wall_s": round(time.perf_counter() - started, 1), "rows": len(rows)}))
    _figure(rows, args)


def _relaxed_start(n: int, box: float, a: float):
    """A random start relaxed with a strong Shardlow thermostat: at a ≤ 25 for 20 ps, then, for a
    stiffer fluid, with a ramped up to its own in five steps of 0.5 ps at Δt = 0.0005 ps."""
    import numpy as np

    from mzdpd.dpd.engine import DPDEngine, State
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    def model(a_: float) -> CGModel:
        force = GrootWarrenForce(a_) if a_ > 0 else None
        return CGModel(
            ("A",), (1.0,), (PairInteraction("A", "A", 1.0, force, WeightFriction(45.0)),), ()
        )

    state = State.random(model(min(a, 25.0)), [n], np.full(3, box), 1.0, 11)
    state = (
        DPDEngine(model(min(a, 25.0)), integrator="shardlow", dt=0.01, kT=1.0, seed=3)
        .run(state, 2000)
        .state
    )
    if a > 25.0:  # ramp a geometrically; the released energy goes to the thermostat
        for k, a_k in enumerate(np.geomspace(25.0, a, 6)[1:]):
            engine = DPDEngine(
                model(float(a_k)),
                integrator="shardlow",
                dt=0.0005,
                kT=1.0,
                seed=4 + k,
                max_temperature_ratio=1.0e6,
            )
            state = engine.run(state, 1000).state
    return state


def _figure(rows, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2), sharey=True)
    for ax, integrator in zip(axes, ("vv", "shardlow"), strict=True):
        sel = [r for r in rows if r["integrator"] in (integrator, "nve")]
        grid = np.full((len(args.stiffness), len(args.gammas)), np.nan)
        for r in sel:
            i, j = args.stiffness.index(r["a"]), args.gammas.index(r["friction_parallel"])
            if r["largest_stable_dt"] is not None:
                grid[i, j] = r["largest_stable_dt"]
        im = ax.imshow(
            np.log10(grid), origin="lower", aspect="auto", cmap="viridis", vmin=-2.5, vmax=-0.4
        )
        ax.set_xticks(range(len(args.gammas)), [f"{g:g}" for g in args.gammas], rotation=45)
        ax.set_yticks(range(len(args.stiffness)), [f"{a:g}" for a in args.stiffness])
        ax.set_xlabel("friction γ (amu/ps)")
        ax.set_title(f"{integrator} (γ = 0: nve)")
        for i in range(grid.shape[0]):
            for j in range(grid.shape[1]):
                unstable = np.isnan(grid[i, j])
                text = "none" if unstable else f"{grid[i, j]:g}"
                color = "k" if unstable else "w"  # NaN cells are drawn white
                ax.text(j, i, text, ha="center", va="center", color=color, fontsize=8)
    axes[0].set_ylabel("conservative stiffness a (kJ mol⁻¹ nm⁻¹)")
    fig.colorbar(im, ax=axes, label="log10 largest stable Δt (ps)")
    fig.suptitle("Largest stable time step with |⟨k_BT⟩/k_BT − 1| ≤ 10 %")
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=110)
    print(json.dumps({"figure": str(args.figure)}))


if __name__ == "__main__":
    main()

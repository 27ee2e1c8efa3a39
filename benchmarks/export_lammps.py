"""Validation of the LAMMPS export (issue 7): the same model, state point and starting state run
in LAMMPS (the PyPI ``lammps`` wheel, 2 MPI ranks where ``mpirun`` exists) and in the built-in
engine; RDF, pressure, temperature and diffusion must agree within their statistical errors.

Systems
-------
* ``gw``: the Groot–Warren fluid, ρ = 3 nm⁻³, a = 25 kJ mol⁻¹ nm⁻¹, γ = 4.5 amu/ps (weight
  exponent 2, hence LAMMPS ``dpd/tstat``), k_BT = 1 kJ/mol, r_c = 1 nm, m = 1 amu.
* ``two_type``: A–B–B trimers (m_A = 1, m_B = 2 amu) at ρ = 3 nm⁻³, asymmetric cutoffs
  (A–A 1.0, A–B 0.9, B–B 0.8 nm), a tabulated B–B force, γ⊥ on A–B and weight exponents 1 and
  1.5 (hence ``dpd/ext/tstat``), a tabulated B–B friction (fitted), a harmonic A–B bond and a
  tabulated B–B bond.

Both engines integrate by velocity Verlet with the friction at the half-step velocities (mzdpd
``vv`` with λ = ½ is LAMMPS ``fix nve`` + DPD pair styles), so they share the time-step bias and
must agree to statistics. Each starts from the same state, equilibrated by the engine first.

Measured on both trajectories by the same estimators (LAMMPS's dump is read back in mzdpd
units): g(r) per type pair (``RadialDistribution``, block errors) and the RDF error
ε_g = ∫|g_LAMMPS − g_mzdpd| dr / ∫ g_mzdpd dr over [0, r_c] with its noise floor
(``validation.metrics.rdf_error``); pressure and kT (block averages of the thermo series); D by
the Einstein fit with particle-subset errors (``mzdpd.analysis.diffusion_coefficient``).
Agreement: |Δ| < 3 σ_Δ for P, kT and D; ε_g ≤ noise floor + 3 σ(ε_g) for each type pair.

Measured (2 cores shared with other jobs, NUMBA_NUM_THREADS=1, N = 3000, 10000 steps of
0.02 ps; LAMMPS − mzdpd, z = Δ/σ_Δ):

    gw, 2 ranks      P 23.7463±0.0073 vs 23.7250±0.0054 (z 2.35), kT 1.0107 vs 1.0106 (z 0.1),
                     D 0.2971±0.0038 vs 0.2999±0.0031 (z −0.6), ε_g 0.0072 (floor 0.0070)
    gw, 1 rank       P z 2.34, kT z 1.0, D z 1.3, ε_g 0.0071 (floor 0.0067)
    gw, seed 7       P 23.7366 vs 23.7354 (z 0.14), kT z −0.2, D z −0.65
    gw, dt 0.01 ps   (20000 steps, seeds 7, 11) P z 0.38, 0.34; kT z −1.0, 2.6; D z −0.9, −0.8
    two_type, 2 ranks  P 10.4624 vs 10.4562 (z 0.74), kT z 0.9, D 0.0817 vs 0.0821 (z −0.4),
                     ε_g A-A 0.021 (floor 0.018), A-B 0.011 (0.009), B-B 0.009 (0.009)
    two_type, 1 rank P z 0.07, kT z −0.1, D z −1.5; every ε_g within floor + 3σ
    --quick --units real: every metric |z| < 1.8 (the friction in kcal mol⁻¹ fs Å⁻²)

All agree by the criteria above. LAMMPS's own ``compute rdf`` equals our estimator on its frames
to 5·10⁻⁶ (the file's rounding). Speed (particle-steps/s): LAMMPS 1 rank 0.44–1.3 M, 2 ranks
0.06–0.22 M (MPI ranks busy-wait for each other on the oversubscribed cores), the engine
(vv, 1 thread) 1.0–2.2 M.

Prints one JSON object per system, then a summary with the command that reproduces it:

    python benchmarks/export_lammps.py                  # both systems (a few minutes)
    python benchmarks/export_lammps.py --quick          # small and short (a smoke test)
    python benchmarks/export_lammps.py --systems gw --ranks 1 --steps 20000
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mzdpd.analysis import (
    RadialDistribution,
    block_average,
    diffusion_coefficient,
    msd_vacf_from_trajectory,
)
from mzdpd.dpd.engine import DPDEngine, State
from mzdpd.export.lammps import (
    export_lammps,
    read_lammps_dump,
    read_lammps_rdf,
    read_lammps_thermo,
    run_lammps,
)
from mzdpd.export.lammps.runner import mpirun
from mzdpd.model import (
    BondType,
    CGModel,
    GrootWarrenForce,
    PairInteraction,
    TabulatedForce,
    TabulatedFriction,
    WeightFriction,
)
from mzdpd.validation.metrics import rdf_error

KT = 1.0
DENSITY = 3.0


def gw_system(n: int, seed: int):
    model = CGModel(
        ("W",),
        (1.0,),
        (PairInteraction("W", "W", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5, 2.0)),),
        provenance={"benchmark": "export_lammps gw"},
    )
    state = State.random(model, [n], (n / DENSITY) ** (1.0 / 3.0), KT, seed)
    return model, state


def two_type_system(n: int, seed: int):
    r = np.linspace(0.0, 0.8, 81)
    rb = np.linspace(0.0, 1.2, 61)
    model = CGModel(
        ("A", "B"),
        (1.0, 2.0),
        (
            PairInteraction("A", "A", 1.0, GrootWarrenForce(25.0), WeightFriction(4.5, 2.0)),
            PairInteraction(
                "A",
                "B",
                0.9,
                GrootWarrenForce(30.0),
                WeightFriction(3.0, 1.0),
                WeightFriction(2.0, 1.5),
            ),
            PairInteraction(
                "B",
                "B",
                0.8,
                TabulatedForce(r, 40.0 * (1.0 - r / 0.8) ** 1.5),
                TabulatedFriction(r, 5.0 * (1.0 - r / 0.8) ** 2),
            ),
        ),
        (
            BondType("AB", "harmonic", k=200.0, r0=0.5),
            # a FENE-like spring as a table; its end (1.2 nm) is far beyond any thermal stretch
            BondType("BB", "table", r=rb, force_values=-150.0 * (rb - 0.45)),
        ),
        provenance={"benchmark": "export_lammps two_type"},
    )
    n_mol = n // 3
    box = (3 * n_mol / DENSITY) ** (1.0 / 3.0)
    rng = np.random.default_rng(seed)
    pos, bonds = [], []
    for m in range(n_mol):
        x0 = rng.random(3) * box
        d1, d2 = rng.normal(size=(2, 3))
        pos += [x0, x0 + 0.5 * d1 / np.linalg.norm(d1)]
        pos.append(pos[-1] + 0.45 * d2 / np.linalg.norm(d2))
        bonds += [(3 * m, 3 * m + 1), (3 * m + 1, 3 * m + 2)]
    pos = np.array(pos)
    types = np.tile([0, 1, 1], n_mol)
    masses = np.array(model.masses)[types]
    vel = rng.normal(size=pos.shape) * np.sqrt(KT / masses)[:, None]
    vel -= (masses[:, None] * vel).sum(0) / masses.sum()
    state = State(pos, vel, box, types, np.array(bonds), np.tile([0, 1], n_mol))
    return model, state


class Frames:
    """Engine sampler: unwrapped positions and velocities every ``interval`` steps."""

    def __init__(self, interval: int):
        self.interval = interval
        self.positions: list[np.ndarray] = []
        self.velocities: list[np.ndarray] = []

    def sample(self, state: State) -> None:
        self.positions.append(state.positions.copy())
        self.velocities.append(state.velocities.copy())


def observables(model, positions, velocities, box, types, dt_sample, rdf_bins, n_blocks=5):
    """g(r) per type pair, D (overall and per type) from a trajectory (T, N, 3)."""
    n_types = len(model.bead_types)
    rdf = RadialDistribution(n_types, model.max_cutoff, rdf_bins)
    for x in positions:
        rdf.accumulate(x, box, types)
    g = rdf.result(n_blocks)
    msd, _ = msd_vacf_from_trajectory(
        positions, None, dt_sample, positions.shape[0] // 2, types=types, n_subsets=8
    )
    d_all = diffusion_coefficient(msd)
    d_type = [diffusion_coefficient(msd, type_index=t) for t in range(n_types)]
    return g, d_all, d_type


def compare(name, a, da, b, db):
    diff = a - b
    sigma = math.hypot(da, db)
    z = diff / sigma if sigma > 0 else math.inf
    return {
        "lammps": a,
        "lammps_error": da,
        "mzdpd": b,
        "mzdpd_error": db,
        "difference": diff,
        "z": z,
        "agree": bool(abs(z) < 3.0),
    }


def run_system(name, args, ranks, work: Path) -> dict:
    make = {"gw": gw_system, "two_type": two_type_system}[name]
    model, state = make(args.n_beads, args.seed)
    engine = DPDEngine(model, integrator="vv", dt=args.dt, kT=KT, seed=args.seed + 1)
    t0 = time.perf_counter()
    state = engine.run(state, args.equilibrate).state
    equilibrate_s = time.perf_counter() - t0
    state.step, state.time, state.forces = 0, 0.0, None

    # ---- LAMMPS ------------------------------------------------------------------------
    ex = export_lammps(
        model,
        work / name,
        state=state,
        kT=KT,
        dt=args.dt,
        steps=args.steps,
        seed=args.seed + 2,
        units=args.units,
        thermo_interval=args.thermo_interval,
        sample_interval=args.sample_interval,
        rdf_bins=args.rdf_bins,
    )
    lrun = run_lammps(ex, n_ranks=ranks)
    th_l = read_lammps_thermo(ex.thermo_file, args.units)
    dump = read_lammps_dump(ex.dump_file, args.units)
    keep = dump.step > 0  # frames after steps interval, 2 interval, ... like the sampler's
    x_l, box = dump.positions[keep], dump.box[0]

    # ---- mzdpd -------------------------------------------------------------------------
    frames = Frames(args.sample_interval)
    res = engine.run(state, args.steps, thermo_interval=args.thermo_interval, samplers=[frames])
    x_m = np.array(frames.positions)

    dt_sample = args.dt * args.sample_interval
    g_l, d_l, dt_l = observables(model, x_l, None, box, state.types, dt_sample, args.rdf_bins)
    g_m, d_m, dt_m = observables(model, x_m, None, box, state.types, dt_sample, args.rdf_bins)

    rdf_rows = {}
    native = read_lammps_rdf(ex.rdf_file, args.units)
    k = 0
    for a in range(len(model.bead_types)):
        for b in range(a, len(model.bead_types)):
            rc = model.pair(model.bead_types[a], model.bead_types[b]).cutoff
            r_max = min(rc, float(g_m.r[-1]))
            m = rdf_error(
                g_m.r, g_l.g[a, b], g_m.g[a, b], r_max, g_l.g_error[a, b], g_m.g_error[a, b]
            )
            rdf_rows[f"{model.bead_types[a]}-{model.bead_types[b]}"] = {
                "rdf_error": m.value,
                "rdf_error_error": m.error,
                "noise_floor": m.noise_floor,
                "r_max_nm": m.r_max,
                "agree": bool(m.value <= m.noise_floor + 3.0 * m.error),
                # LAMMPS's own compute rdf against ours on the LAMMPS frames (normalisation
                # N(N-1) vs N^2 and the frame at step 0 aside, the same histogram)
                "lammps_compute_rdf_max_abs_diff": float(np.max(np.abs(native.g[k] - g_l.g[a, b]))),
            }
            k += 1

    skip = 1  # the starting record (step 0) of both thermo series
    p_l = block_average(th_l.pressure[skip:], 10)
    p_m = block_average(res.thermo.pressure[skip:], 10)
    kt_l = block_average(th_l.kT[skip:], 10)
    kt_m = block_average(res.thermo.kT_kinetic[skip:], 10)
    out = {
        "system": name,
        "n_beads": int(state.n_particles),
        "n_bonds": int(state.bonds.shape[0]),
        "box_nm": float(box[0]),
        "kT_kJ_per_mol": KT,
        "dt_ps": args.dt,
        "steps": args.steps,
        "simulated_ps": args.steps * args.dt,
        "units": args.units,
        "pair_style": ex.pair_style,
        "friction_fit": ex.fit_errors(),
        "table_interpolation_error": {
            p.pair: {
                "r2_weighted": p.table_interpolation_error,
                "max": p.table_interpolation_max_error,
            }
            for p in ex.pairs
            if p.table_keyword
        },
        "pressure_kJ_mol_nm3": compare("P", *p_l, *p_m),
        "kT_kinetic": compare("kT", *kt_l, *kt_m),
        "D_nm2_per_ps": compare("D", d_l.D, d_l.D_error, d_m.D, d_m.D_error),
        "D_by_type": {
            model.bead_types[t]: compare(
                "D", dt_l[t].D, dt_l[t].D_error, dt_m[t].D, dt_m[t].D_error
            )
            for t in range(len(model.bead_types))
        }
        if len(model.bead_types) > 1
        else None,
        "D_fit_range_ps": list(d_m.fit_range),
        "rdf": rdf_rows,
        "lammps": {
            "ranks": ranks,
            "wall_s": lrun.wall_time,
            "particle_steps_per_s": state.n_particles * args.steps / lrun.wall_time,
            "command": " ".join(lrun.command),
        },
        "mzdpd": {
            "integrator": "vv (lambda 0.5)",
            "threads": int(__import__("numba").get_num_threads()),
            "wall_s": res.wall_time,
            "particle_steps_per_s": state.n_particles * args.steps / res.wall_time,
            "equilibration_s": equilibrate_s,
        },
    }
    out["agree"] = bool(
        out["pressure_kJ_mol_nm3"]["agree"]
        and out["kT_kinetic"]["agree"]
        and out["D_nm2_per_ps"]["agree"]
        and all(r["agree"] for r in rdf_rows.values())
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--systems", default="gw,two_type")
    parser.add_argument("--n-beads", type=int, default=3000)
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--equilibrate", type=int, default=2000)
    parser.add_argument("--dt", type=float, default=0.02, help="ps")
    parser.add_argument("--units", default="lj", choices=("lj", "real"))
    parser.add_argument("--thermo-interval", type=int, default=10)
    parser.add_argument("--sample-interval", type=int, default=50)
    parser.add_argument("--rdf-bins", type=int, default=100)
    parser.add_argument("--ranks", type=int, default=None, help="default: 2 if mpirun exists")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=Path, default=None, help="keep the LAMMPS runs here")
    parser.add_argument("--quick", action="store_true", help="900 beads, 2000 steps")
    args = parser.parse_args()
    if args.quick:
        args.n_beads, args.steps, args.equilibrate = 900, 2000, 500
        args.sample_interval = 20
    ranks = args.ranks if args.ranks is not None else (2 if mpirun() else 1)
    command = "NUMBA_NUM_THREADS=1 python " + " ".join(shlex.quote(a) for a in sys.argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mzdpd-lammps-") as tmp:
        work = args.out if args.out is not None else Path(tmp)
        for name in args.systems.split(","):
            row = run_system(name, args, ranks, work)
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(
        json.dumps(
            {
                "benchmark": "export_lammps",
                "all_agree": all(r["agree"] for r in rows),
                "systems": {r["system"]: r["agree"] for r in rows},
                "command": command,
            }
        )
    )


if __name__ == "__main__":
    main()

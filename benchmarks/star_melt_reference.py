"""Benchmark: the Grest–Kremer star melt in OpenMM against LAMMPS (issue 3, docs/design.md §3).

The reference state of data/reference/star_melt_f12_n5_lammps.json: 27 stars of a core
and f = 12 arms of n = 5 beads (1647 beads), ρσ³ = 0.85, k_BT = ε, WCA between all pairs and
FENE bonds (k = 30, R0 = 1.5), Langevin thermostat with damping 2 τ (friction 0.5 ps⁻¹),
Δt = 0.005 τ, as in.star_melt.lammps: 40000 equilibration steps, then 200000 production steps
of which the first 20000 are discarded (averages over 900 τ), errors from 10 blocks. The
starting configuration comes from ``mzdpd.md.systems.build_star_melt`` at the final density
(LAMMPS instead compresses from a dilute box), dynamics is OpenMM's LangevinMiddleIntegrator
on the CPU platform.

Every ``--sample-every`` steps it records the virial pressure
(``mzdpd.md.pressure.VirialPressure``, atomic scaling, instantaneous kinetic term), the
mass-weighted ⟨Rg²⟩ over all 61 beads of each star, the potential energy per bead including
the +ε WCA shift, the FENE + bonded-WCA energy per bead (LAMMPS' ``ebond``) and the kinetic
temperature 2K/(3N), and prints one JSON object with these (block-average errors), the LAMMPS
numbers beside them, ⟨Rg²⟩ against seven independent LAMMPS runs
(data/reference/star_melt_f12_n5_lammps_ensemble.json: Rg² relaxes over 50–70 τ, so one run's
block error is about 3× too small and the reference's 5.04 ± 0.01 is one draw from 4.99 ±
0.025), the difference in combined standard errors, timings and the estimated
time of the full run. ``--integrator vv-langevin`` runs LAMMPS' own scheme (velocity Verlet
with Langevin forces), whose O(Δt²) configurational bias raises the energies above
LangevinMiddleIntegrator's; ``--series FILE`` keeps the samples.

Reproduce:
    python benchmarks/star_melt_reference.py                          # the full protocol
    python benchmarks/star_melt_reference.py --equil 20000 --steps 60000   # a short check
    python benchmarks/star_melt_reference.py --integrator vv-langevin      # LAMMPS' integrator
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ENSEMBLE_FILE = (
    Path(__file__).resolve().parents[1]
    / "data"
    / "reference"
    / "star_melt_f12_n5_lammps_ensemble.json"
)
REFERENCE_FILE = (
    Path(__file__).resolve().parents[1] / "data" / "reference" / "star_melt_f12_n5_lammps.json"
)
KEYS = (
    "T",
    "pressure",
    "rg2_mass_weighted_all_beads",
    "potential_energy_per_bead_with_wca_shift",
    "fene_plus_bonded_wca_energy_per_bead",
)


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=200000, help="production steps (200000)")
    p.add_argument("--equil", type=int, default=40000, help="equilibration steps (40000)")
    p.add_argument(
        "--discard", type=int, default=None, help="production steps not averaged (steps/10)"
    )
    p.add_argument("--sample-every", type=int, default=200, help="steps between samples (200)")
    p.add_argument("--dt", type=float, default=0.005, help="time step in τ = ps (0.005)")
    p.add_argument("--damp", type=float, default=2.0, help="Langevin damping time in τ (2)")
    p.add_argument(
        "--integrator",
        choices=("middle", "vv-langevin"),
        default="middle",
        help="LangevinMiddleIntegrator (default) or velocity Verlet with LAMMPS' fix langevin",
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--blocks", type=int, default=10)
    p.add_argument("--series", type=Path, default=None, help="write the sample series (JSON)")
    return p.parse_args(argv)


def vv_langevin(openmm, kT: float, friction: float, dt: float):
    """Velocity Verlet with LAMMPS' ``fix langevin`` forces: after the first half kick and the
    drift, F_L = −γ m v + √(2 γ m k_BT / Δt) ξ is added to the new forces (v the half-step
    velocity); it is O(Δt²) biased in configurations, as LAMMPS' run is (Gaussian ξ here,
    uniform in LAMMPS: same variance)."""
    integ = openmm.CustomIntegrator(dt)
    integ.addGlobalVariable("gamma", friction)
    integ.addGlobalVariable("kT", kT)
    integ.addPerDofVariable("fl", 0.0)
    integ.addUpdateContextState()
    integ.addComputePerDof("v", "v + 0.5*dt*(f + fl)/m")
    integ.addComputePerDof("x", "x + dt*v")
    integ.addComputePerDof("fl", "-gamma*m*v + sqrt(2*gamma*m*kT/dt)*gaussian")
    integ.addComputePerDof("v", "v + 0.5*dt*(f + fl)/m")
    return integ


def main(argv=None) -> dict:
    args = parse(argv)
    discard = args.steps // 10 if args.discard is None else args.discard
    started = time.perf_counter()
    import openmm

    from mzdpd.analysis import block_average
    from mzdpd.md.pressure import VirialPressure
    from mzdpd.md.systems import FENE_K, FENE_R0, build_star_melt, lj_shift_energy

    md = build_star_melt(n_stars=27, arms=12, beads_per_arm=5, density=0.85, kT=1.0, seed=args.seed)
    build_s = time.perf_counter() - started
    n, per_star = md.n_atoms, 1 + 12 * 5
    if args.integrator == "middle":
        integrator = openmm.LangevinMiddleIntegrator(md.temperature, 1.0 / args.damp, args.dt)
    else:
        integrator = vv_langevin(openmm, md.kT, 1.0 / args.damp, args.dt)
    integrator.setRandomNumberSeed(args.seed)
    platform = openmm.Platform.getPlatformByName("CPU")
    context = openmm.Context(md.system, integrator, platform, {"Threads": str(args.threads)})
    context.setPositions(md.positions)
    context.setVelocitiesToTemperature(md.temperature, args.seed)
    pressure = VirialPressure.for_system(md)
    box = md.box
    kj = openmm.unit.kilojoule_per_mole

    def progress(label: str, done: int, total: int, t0: float) -> None:
        print(
            f"{label}: {done}/{total} steps, {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    def run(label: str, steps: int, chunk: int, sample=None) -> float:
        t0, spent, done, last = time.perf_counter(), 0.0, 0, 0
        while done < steps:
            k = min(chunk, steps - done)
            t = time.perf_counter()
            integrator.step(k)
            spent += time.perf_counter() - t
            done += k
            if sample is not None:
                sample(done)
            if done - last >= max(steps // 10, 1) or done == steps:
                progress(label, done, steps, t0)
                last = done
        return spent

    samples: dict[str, list[float]] = {k: [] for k in KEYS}
    sample_time = [0.0]
    sample_steps: list[int] = []

    def sample(done: int) -> None:
        if done <= discard:
            return
        t = time.perf_counter()
        sample_steps.append(done)
        state = context.getState(getPositions=True, getEnergy=True)
        x = state.getPositions(asNumpy=True)._value
        samples["T"].append(2.0 * state.getKineticEnergy().value_in_unit(kj) / (3 * n) / md.kT)
        samples["pressure"].append(pressure.from_context(context))
        u = state.getPotentialEnergy().value_in_unit(kj) + lj_shift_energy(x, box, md.nonbonded)
        samples["potential_energy_per_bead_with_wca_shift"].append(u / n)
        d = x[md.bonds[:, 0]] - x[md.bonds[:, 1]]
        r2 = np.einsum("ij,ij->i", d - box * np.round(d / box), d - box * np.round(d / box))
        fene = -0.5 * FENE_K * FENE_R0**2 * np.log(1.0 - r2 / FENE_R0**2)
        s6 = np.where(r2 < 2.0 ** (1.0 / 3.0), r2**-3, 0.0)
        wca = np.where(s6 > 0, 4.0 * (s6 * s6 - s6) + 1.0, 0.0)
        samples["fene_plus_bonded_wca_energy_per_bead"].append(float(np.sum(fene + wca)) / n)
        xs = x.reshape(-1, per_star, 3)
        rel = xs - xs[:, :1]
        rel -= box * np.round(rel / box)  # each star whole around its core
        m = md.masses.reshape(-1, per_star, 1)
        com = (m * rel).sum(axis=1, keepdims=True) / m.sum(axis=1, keepdims=True)
        rg2 = (m * (rel - com) ** 2).sum(axis=(1, 2)) / m.sum(axis=(1, 2))
        samples["rg2_mass_weighted_all_beads"].append(float(rg2.mean()))
        sample_time[0] += time.perf_counter() - t

    equil_s = run("equilibration", args.equil, max(args.sample_every, 1000))
    prod_s = run("production", args.steps, args.sample_every, sample)
    total_s = time.perf_counter() - started

    ours = {k: list(block_average(np.array(v), args.blocks)) for k, v in samples.items()}
    steps_per_s = (args.equil + args.steps) / (equil_s + prod_s)
    n_samples = len(samples["pressure"])
    sample_cost = sample_time[0] / max(n_samples, 1)
    full_steps, full_samples = 40000 + 200000, (200000 - 20000) // 200
    estimate = build_s + full_steps / steps_per_s + full_samples * sample_cost
    result = {
        "benchmark": "star_melt_reference",
        "command": "python benchmarks/star_melt_reference.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "full_run_command": "python benchmarks/star_melt_reference.py",
        "system": {
            "n_stars": 27,
            "arms": 12,
            "beads_per_arm": 5,
            "n_beads": n,
            "density": 0.85,
            "box_length": float(box[0]),
            "kT": md.kT,
        },
        "protocol": {
            "integrator": (
                "LangevinMiddleIntegrator"
                if args.integrator == "middle"
                else "velocity Verlet + Langevin forces (LAMMPS fix nve + fix langevin)"
            ),
            "dt": args.dt,
            "friction_per_ps": 1.0 / args.damp,
            "equilibration_steps": args.equil,
            "production_steps": args.steps,
            "discarded_production_steps": discard,
            "sample_every": args.sample_every,
            "n_samples": n_samples,
            "blocks": args.blocks,
            "seed": args.seed,
            "platform": "CPU",
            "threads": args.threads,
        },
        "openmm": ours,
    }
    if REFERENCE_FILE.exists():
        ref = json.loads(REFERENCE_FILE.read_text())
        result["lammps"] = {k: ref[k] for k in KEYS if k in ref}
        result["lammps_box_length"] = ref.get("box_length")
        diff = {}
        for k in KEYS:
            if k in ref and math.isfinite(ours[k][1]):
                err = math.hypot(ours[k][1], ref[k][1])
                diff[k] = (ours[k][0] - ref[k][0]) / err
        result["difference_in_combined_errors"] = diff
    if ENSEMBLE_FILE.exists():
        # the reference's Rg² error is a 900 τ run's block error, about 3x too small (Rg²
        # relaxes over 50-70 τ): compare with seven independent LAMMPS runs instead, one run's
        # real error being their spread
        ensemble = json.loads(ENSEMBLE_FILE.read_text())["rg2_seven_runs"]
        err = math.hypot(ensemble["single_run_sd"], ensemble["standard_error"])
        result["rg2_against_lammps_ensemble"] = {
            "lammps_mean_of_7_runs": ensemble["mean"],
            "lammps_single_run_sd": ensemble["single_run_sd"],
            "difference": ours["rg2_mass_weighted_all_beads"][0] - ensemble["mean"],
            "difference_in_errors": (ours["rg2_mass_weighted_all_beads"][0] - ensemble["mean"])
            / err,
        }
    result["timing"] = {
        "build_s": round(build_s, 2),
        "equilibration_s": round(equil_s, 1),
        "production_dynamics_s": round(prod_s, 1),
        "sampling_s": round(sample_time[0], 1),
        "total_s": round(total_s, 1),
        "steps_per_s": round(steps_per_s, 1),
        "atom_steps_per_s": round(steps_per_s * n),
        "sample_cost_s": round(sample_cost, 4),
        "estimated_full_run_s": round(estimate),
    }
    import openmm as _openmm

    result["openmm_version"] = _openmm.__version__
    if args.series is not None:
        series = {"production_step": sample_steps, **samples}
        args.series.write_text(json.dumps(series))
        result["series_file"] = str(args.series)
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()

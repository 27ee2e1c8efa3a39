"""Validation of the OpenMM export (issue #7): the exported model run by openmm.DPDIntegrator
against the built-in engine at the same state point.

The Groot–Warren fluid (one bead type, m = 1 amu, r_c = 1 nm, a = 25 kJ mol⁻¹ nm⁻¹,
γ∥ = 4.5 (1 − r/r_c)² amu/ps, no γ⊥, k_BT = 1 kJ/mol, ρ = 3 nm⁻³): its friction is exactly
OpenMM's form, so the two runs differ only by their integrators (OpenMM: LFMiddle with the pair
thermostat after the half drift; mzdpd: ``shardlow``, the exact pair update then velocity
Verlet) and their noise. Procedure:

1. ``State.random`` with N beads, equilibrated by the engine (``--equilibration`` steps);
2. :func:`mzdpd.export.openmm.export_openmm` of the model and that state;
3. the generated ``run_openmm.py`` runs ``--steps`` steps on OpenMM's CPU platform (1 thread),
   sampling every ``--interval`` steps (unwrapped positions, kT, virial pressure);
4. the engine runs the same number of steps from the same state (same N, box, k_BT, Δt),
   sampling at the same interval;
5. both trajectories go through the same estimators: ``RadialDistribution`` (block errors),
   ``MeanSquaredDisplacement`` + ``diffusion_coefficient`` (particle-subset errors, same lags
   and fit range), and the pressure P = (Σ m v² + W)/(3V) with the virial W of the exported
   virial System, block-averaged (the engine's own thermo pressure, which also holds the
   dissipative–random virial of the pair updates, is reported beside it).

Printed JSON: the fit error of the exported friction, the RDF error
∫|g_OpenMM − g_mzdpd| dr / ∫ g_mzdpd dr over [0, r_c] with the same integral of the combined
standard error (its noise level) and χ²/bin over [0, r_max]; P ± error and D ± error of each run,
z = Δ/√(σ₁² + σ₂²) and ``agree`` (|z| < 3; RDF: χ²/bin < 2); kT of each; run times.

Defaults: N = 1000 (box 6.93 nm), Δt = 0.01 ps, 4000 engine equilibration steps, 16000
production steps (160 ps) sampled every 20 steps, 60 MSD lags. ``--quick``: Δt = 0.02 ps,
8000 steps sampled every 10, 2000 equilibration steps (half the cost).

Reproduce (both runs are deterministic: OpenMM's seeded Reference/CPU DPD and the engine's
counter-based noise; the JSON repeats bit for bit):
    NUMBA_NUM_THREADS=1 python benchmarks/export_openmm.py            # 4 CPU-min, 1 core
    NUMBA_NUM_THREADS=1 python benchmarks/export_openmm.py --quick    # 2.2 CPU-min

Measured here (openmm 8.6.1, 2 cores shared with other jobs, 1 thread each):

    Δt = 0.01 ps (default)     OpenMM                 mzdpd (shardlow)        z
    P (kJ mol⁻¹ nm⁻³)          23.6571 ± 0.0076       23.6483 ± 0.0065        +0.88
    virial part W/3V           20.6532 ± 0.0032       20.6453 ± 0.0024        +1.96
    D (nm²/ps)                 0.2916 ± 0.0019        0.2930 ± 0.0026         −0.43
    kT (kJ/mol)                1.0023 ± 0.0021        1.0020 ± 0.0022         +0.10
    RDF error over [0, r_c]    0.0041 (noise 0.0037), χ²/bin 1.15 over 99 bins
    Δt = 0.02 ps (--quick)
    P                          23.6403 ± 0.0073       23.6601 ± 0.0052        −2.21
    virial part                20.6558 ± 0.0032       20.6491 ± 0.0039        +1.30
    D                          0.2865 ± 0.0021        0.2932 ± 0.0021         −2.23
    kT                         0.9958 ± 0.0027        1.0047 ± 0.0016         −2.77
    RDF error                  0.0042 (noise 0.0039), χ²/bin 1.22

At Δt = 0.02 ps the two integrators' O(Δt²) biases show (OpenMM's kinetic temperature from
its leapfrog half-step velocities is 0.4 % low, the engine's velocity-Verlet part 0.5 % high;
the pressure differs by ρ ΔkT, its virial part agrees); at 0.01 ps every difference is within
2σ. Speed: OpenMM's DPDIntegrator on the CPU platform ran at 33–60 steps/s for N = 1000
(≈ 17–30 ms/step, of which ~7 ms the CustomNonbondedForce; the DPD pair thermostat runs on the
Reference-derived path), the engine at 600–870 steps/s, one thread each.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _z(a: float, ea: float, b: float, eb: float) -> float:
    s = math.sqrt(ea**2 + eb**2)
    return (a - b) / s if s > 0 else math.inf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-particles", type=int, default=1000)
    parser.add_argument("--density", type=float, default=3.0, help="beads per nm^3")
    parser.add_argument("--dt", type=float, default=None, help="ps (default 0.01)")
    parser.add_argument("--steps", type=int, default=None, help="production steps of each run")
    parser.add_argument("--equilibration", type=int, default=None, help="engine steps first")
    parser.add_argument("--interval", type=int, default=None, help="steps between samples")
    parser.add_argument(
        "--quick", action="store_true", help="dt 0.02 ps, 8000 steps every 10, 2000 equilibration"
    )
    parser.add_argument("--n-lags", type=int, default=60, help="MSD lags (samples)")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", default=None, help="directory of the export (default: temp)")
    args = parser.parse_args()
    defaults = (0.02, 8000, 2000, 10) if args.quick else (0.01, 16000, 4000, 20)
    for key, value in zip(("dt", "steps", "equilibration", "interval"), defaults, strict=True):
        if getattr(args, key) is None:
            setattr(args, key, value)

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import numba
    import openmm

    from mzdpd.analysis import (
        MeanSquaredDisplacement,
        RadialDistribution,
        block_average,
        diffusion_coefficient,
    )
    from mzdpd.dpd.engine import DPDEngine, State
    from mzdpd.export.openmm import export_openmm
    from mzdpd.model import CGModel, GrootWarrenForce, PairInteraction, WeightFriction

    numba.set_num_threads(1)
    command = " ".join([sys.executable, *sys.argv])
    kT, rc = 1.0, 1.0
    model = CGModel(
        ("A",),
        (1.0,),
        (PairInteraction("A", "A", rc, GrootWarrenForce(25.0), WeightFriction(4.5)),),
    )
    n = args.n_particles
    box = (n / args.density) ** (1.0 / 3.0)
    engine = DPDEngine(model, integrator="shardlow", dt=args.dt, kT=kT, seed=args.seed)
    started = time.perf_counter()
    eq = engine.run(State.random(model, [n], box, kT, args.seed), args.equilibration)
    state = eq.state
    state.forces = None
    t_eq = time.perf_counter() - started

    tmp = None
    if args.out is None:
        tmp = tempfile.TemporaryDirectory()
        out_dir = Path(tmp.name)
    else:
        out_dir = Path(args.out)
    export = export_openmm(
        model, out_dir / "gw.xml", kT=kT, dt=args.dt, seed=args.seed + 1, state=state
    )

    # ---- OpenMM: the generated script, CPU platform, one thread
    started = time.perf_counter()
    proc = subprocess.run(
        [
            sys.executable,
            str(export.script),
            "--steps",
            str(args.steps),
            "--equilibration",
            "0",
            "--interval",
            str(args.interval),
            "--threads",
            "1",
            "--platform",
            "CPU",
            "--rdf-interval",
            str(10**9),  # the script's own RDF once; the comparison uses mzdpd's estimator
            "--n-lags",
            str(args.n_lags),
            "--save-positions",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    t_openmm = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"run_openmm.py failed:\n{proc.stderr}")
    script_summary = json.loads(proc.stdout)
    omm = np.load(out_dir / "gw.run.npz")

    # ---- mzdpd: same steps, same sampling
    class Frames:
        interval = args.interval

        def __init__(self) -> None:
            self.x: list[np.ndarray] = []
            self.v: list[np.ndarray] = []

        def sample(self, s: State) -> None:
            self.x.append(s.positions.copy())
            self.v.append(s.velocities.copy())

    frames = Frames()
    started = time.perf_counter()
    run = engine.run(state, args.steps, thermo_interval=args.interval, samplers=[frames])
    t_mzdpd = time.perf_counter() - started

    # ---- the same estimators on both
    ser = openmm.XmlSerializer
    virial = ser.deserialize(Path(export.virial_system).read_text())
    vctx = openmm.Context(
        virial,
        openmm.VerletIntegrator(args.dt),
        openmm.Platform.getPlatformByName("CPU"),
        {"Threads": "1"},
    )
    volume = float(np.prod(state.box))

    def pressure(x: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        vctx.setPositions(x)
        w = vctx.getState(getEnergy=True).getPotentialEnergy()._value
        mv2 = float((v * v).sum())  # m = 1 amu
        return (mv2 + w) / (3.0 * volume), mv2 / (3 * n - 3)

    sample_dt = args.interval * args.dt
    r_max = min(2.5 * rc, 0.49 * box)
    results = {}
    for name, xs, kts, ps in (
        ("openmm", omm["positions"], omm["kT"], omm["pressure"]),
        ("mzdpd", np.array(frames.x), None, None),
    ):
        if name == "mzdpd":
            pk = np.array([pressure(x, v) for x, v in zip(frames.x, frames.v, strict=True)])
            ps, kts = pk[:, 0], pk[:, 1]
        rdf = RadialDistribution(1, r_max, 100)
        msd = MeanSquaredDisplacement(n, args.n_lags, sample_dt, n_subsets=10)
        types = np.zeros(n, dtype=np.int64)
        for x in xs:
            rdf.accumulate(x, state.box, types)
            msd.accumulate(x)
        g = rdf.result(n_blocks=10)
        d = diffusion_coefficient(msd.result())
        p, p_err = block_average(ps, 10)
        t, t_err = block_average(kts, 10)
        # the configurational (virial) part W/(3V) alone: free of the velocity estimator
        pc, pc_err = block_average(
            np.asarray(ps) - np.asarray(kts) * (3 * n - 3) / (3 * volume), 10
        )
        results[name] = {
            "rdf": g,
            "D": d,
            "P": (p, p_err),
            "kT": (t, t_err),
            "P_conf": (pc, pc_err),
        }

    go, gm = results["openmm"]["rdf"], results["mzdpd"]["rdf"]
    r = gm.r
    inside = r <= rc
    dg = np.abs(go.g[0, 0] - gm.g[0, 0])
    sigma = np.hypot(go.g_error[0, 0], gm.g_error[0, 0])
    norm = float(np.trapezoid(gm.g[0, 0][inside], r[inside]))
    rdf_error = float(np.trapezoid(dg[inside], r[inside])) / norm
    rdf_noise = float(np.trapezoid(sigma[inside] * math.sqrt(2 / math.pi), r[inside])) / norm
    ok = sigma > 0
    chi2 = float(np.mean((dg[ok] / sigma[ok]) ** 2))

    (po, pe_o), (pm, pe_m) = results["openmm"]["P"], results["mzdpd"]["P"]
    do, dm = results["openmm"]["D"], results["mzdpd"]["D"]
    (to, te_o), (tm, te_m) = results["openmm"]["kT"], results["mzdpd"]["kT"]
    th = run.thermo
    p_thermo, p_thermo_err = block_average(th.pressure[1:], 10)
    z_p = _z(po, pe_o, pm, pe_m)
    z_d = _z(do.D, do.D_error, dm.D, dm.D_error)
    (pco, pce_o), (pcm, pce_m) = results["openmm"]["P_conf"], results["mzdpd"]["P_conf"]
    z_pc = _z(pco, pce_o, pcm, pce_m)
    z_t = _z(to, te_o, tm, te_m)
    fit = export.friction[0]
    report = {
        "benchmark": "export_openmm",
        "command": command,
        "openmm_version": openmm.__version__,
        "n_particles": n,
        "box_nm": round(box, 5),
        "kT": kT,
        "dt_ps": args.dt,
        "steps": args.steps,
        "sample_interval_steps": args.interval,
        "friction_fit": {
            "gamma0_amu_per_ps": fit.gamma0,
            "openmm_friction_per_ps": fit.openmm_friction,
            "rms_error": fit.rms_error,
            "relative_error": fit.relative_error,
        },
        "unexported_perpendicular": [u.pair for u in export.unexported_perpendicular],
        "force_table_error_kJ_mol_nm": export.force_table_error,
        "rdf": {
            "error_l1_over_rc": rdf_error,
            "noise_l1_over_rc": rdf_noise,
            "chi2_per_bin": chi2,
            "n_bins": int(ok.sum()),
            "agree": chi2 < 2.0,
        },
        "pressure_kJ_mol_nm3": {
            "openmm": [po, pe_o],
            "mzdpd": [pm, pe_m],
            "mzdpd_thermo_with_pair_update_virial": [p_thermo, p_thermo_err],
            "z": z_p,
            "agree": abs(z_p) < 3.0,
            "virial_part_openmm": [pco, pce_o],
            "virial_part_mzdpd": [pcm, pce_m],
            "virial_part_z": z_pc,
        },
        "diffusion_nm2_per_ps": {
            "openmm": [do.D, do.D_error],
            "mzdpd": [dm.D, dm.D_error],
            "fit_range_ps": list(dm.fit_range),
            "z": z_d,
            "agree": abs(z_d) < 3.0,
        },
        "kT_kinetic": {
            "openmm": [to, te_o],
            "mzdpd": [tm, te_m],
            "z": z_t,
            "note": "OpenMM's State velocities are the leapfrog half-step ones",
        },
        "time_s": {
            "engine_equilibration": round(t_eq, 2),
            "openmm_script_total": round(t_openmm, 2),
            "openmm_steps_per_s": round(script_summary["steps_per_s"], 2),
            "mzdpd_production": round(t_mzdpd, 2),
            "mzdpd_steps_per_s": round(args.steps / t_mzdpd, 2),
        },
        "agree": bool(chi2 < 2.0 and abs(z_p) < 3.0 and abs(z_d) < 3.0),
    }
    print(json.dumps(report, indent=2, default=float))
    print(f"reproduce: {command}", file=sys.stderr)
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()

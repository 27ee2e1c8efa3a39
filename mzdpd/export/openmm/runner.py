"""The standalone run script written next to an OpenMM export (needs only openmm and numpy):
it loads the System, DPDIntegrator, State and virial System, runs them and writes thermo (kT,
pressure), RDF and MSD to an npz."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mzdpd import __version__
from mzdpd.io.atomic import atomic_write_text

__all__ = ["RUN_SCRIPT", "write_run_script"]


def write_run_script(path: Path, system_file: str, notes: Sequence[str] = ()) -> Path:
    """Write :data:`RUN_SCRIPT` to ``path``, its default System file ``system_file``, with
    ``notes`` (what the export changed) as comments below the first line."""
    text = RUN_SCRIPT.replace("@SYSTEM@", system_file).replace("@VERSION@", __version__)
    if notes:
        first, _, rest = text.partition("\n")
        text = "\n".join([first, *(f"# NOTE: {n}" for n in notes), rest])
    atomic_write_text(path, text)
    return path


RUN_SCRIPT = r'''#!/usr/bin/env python
"""Run an mzdpd model exported to OpenMM (written by mzdpd @VERSION@, mzdpd.export.openmm).

Loads SYSTEM.xml, SYSTEM.integrator.xml (openmm.DPDIntegrator), SYSTEM.state.xml and
SYSTEM.virial.xml, runs --equilibration then --steps steps and samples every --interval steps:

    time (ps), kT = sum m v^2 / (3N - 3) (kJ/mol; DPD conserves momentum),
    potential energy (kJ/mol),
    pressure P = (sum m v^2 + W) / (3V) (kJ mol-1 nm-3), W = sum_pairs r f(r) + bonds, the virial
        evaluated as the "energy" of the virial System,
    unwrapped positions (nm; with --save-positions),
    RDF g_ab(r) per bead-type pair (ideal-gas normalisation N_a N_b / V, pairs a <= b),
    MSD(t) (multiple time origins) and D = slope / 6 over 20-80 % of the lags (nm^2/ps).

Everything goes to --out (npz) and a JSON summary is printed. Units: nm, ps, amu, kJ/mol, K.
OpenMM's DPD is slow on the CPU platform and fast on GPUs (--platform CUDA|OpenCL|HIP).

    python run_openmm.py --steps 20000 --interval 20 --platform CPU --threads 1
"""

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import openmm

HERE = Path(__file__).resolve().parent
DEFAULT_SYSTEM = "@SYSTEM@"


def rdf_counts(pos, box, types, n_types, r_max, n_bins):
    """Histogram of pair distances (minimum image) per type pair (a <= b), (T, T, n_bins)."""
    counts = np.zeros((n_types, n_types, n_bins))
    n = pos.shape[0]
    for i in range(n - 1):
        d = pos[i + 1 :] - pos[i]
        d -= box * np.round(d / box)
        r = np.sqrt((d * d).sum(1))
        keep = r < r_max
        if not np.any(keep):
            continue
        a = types[i]
        b = types[i + 1 :][keep]
        k = (r[keep] / r_max * n_bins).astype(np.int64)
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        np.add.at(counts, (lo, hi, k), 1.0)
    return counts


class RingMSD:
    """MSD(k) = <|x(t0 + k) - x(t0)|^2> over every origin t0 and particle, lags k < n_lags,
    streamed over a ring buffer of the last n_lags frames (memory n_lags N 3 floats)."""

    def __init__(self, n, n_lags):
        self.ring = np.zeros((n_lags, n, 3))
        self.sums = np.zeros(n_lags)
        self.origins = np.zeros(n_lags)
        self.count = 0

    def add(self, x):
        n_lags = self.ring.shape[0]
        head = self.count % n_lags
        self.ring[head] = x
        valid = min(self.count + 1, n_lags)
        lags = np.arange(valid)
        d = x - self.ring[(head - lags) % n_lags]
        self.sums[:valid] += (d * d).sum(-1).mean(-1)
        self.origins[:valid] += 1
        self.count += 1

    def curve(self):
        valid = self.origins > 0
        return self.sums[valid] / self.origins[valid]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("system", nargs="?", default=str(HERE / DEFAULT_SYSTEM))
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--equilibration", type=int, default=1000)
    parser.add_argument("--interval", type=int, default=10, help="steps between samples")
    parser.add_argument("--platform", default="CPU")
    parser.add_argument("--threads", type=int, default=None, help="CPU platform threads")
    parser.add_argument("--rdf-bins", type=int, default=100)
    parser.add_argument("--rdf-interval", type=int, default=10, help="samples between RDF frames")
    parser.add_argument("--n-lags", type=int, default=200)
    parser.add_argument("--no-minimize", action="store_true")
    parser.add_argument(
        "--save-positions", action="store_true", help="store every sample's positions (N 3 each)"
    )
    parser.add_argument("--out", default=None, help="npz output (default SYSTEM.run.npz)")
    args = parser.parse_args()

    system_path = Path(args.system)
    stem = system_path.with_suffix("")
    meta = json.loads(Path(f"{stem}.json").read_text())
    ser = openmm.XmlSerializer
    system = ser.deserialize(system_path.read_text())
    virial_system = ser.deserialize(Path(f"{stem}.virial.xml").read_text())
    integrator = ser.deserialize(Path(f"{stem}.integrator.xml").read_text())
    state0 = ser.deserialize(Path(f"{stem}.state.xml").read_text())

    platform = openmm.Platform.getPlatformByName(args.platform)
    props = {}
    if args.platform == "CPU":
        threads = args.threads or int(os.environ.get("OPENMM_CPU_THREADS", "0") or 0)
        if threads:
            props["Threads"] = str(threads)
    context = openmm.Context(system, integrator, platform, props)
    context.setState(state0)
    vcontext = openmm.Context(
        virial_system, openmm.VerletIntegrator(integrator.getStepSize()), platform, props
    )

    n = system.getNumParticles()
    masses = np.array([system.getParticleMass(i)._value for i in range(n)])
    types = np.array([integrator.getParticleType(i) for i in range(n)], dtype=np.int64)
    n_types = len(meta["bead_types"])
    box = np.array([state0.getPeriodicBoxVectors()[k][k]._value for k in range(3)])
    volume = float(np.prod(box))
    r_max = min(0.5 * box.min(), 2.5 * meta["max_cutoff"])

    if meta.get("minimize") and not args.no_minimize:
        openmm.LocalEnergyMinimizer.minimize(context, 1.0, 2000)
        context.setVelocities(state0.getVelocities())

    started = time.perf_counter()
    integrator.step(args.equilibration)
    n_samples = args.steps // args.interval
    t = np.zeros(n_samples)
    kT = np.zeros(n_samples)
    pressure = np.zeros(n_samples)
    potential = np.zeros(n_samples)
    frames = np.zeros((n_samples if args.save_positions else 0, n, 3))
    ring = RingMSD(n, args.n_lags)
    counts = np.zeros((n_types, n_types, args.rdf_bins))
    n_rdf = 0
    for s in range(n_samples):
        integrator.step(args.interval)
        st = context.getState(getPositions=True, getVelocities=True, getEnergy=True)
        x = st.getPositions(asNumpy=True)._value
        v = st.getVelocities(asNumpy=True)._value
        mv2 = float((masses[:, None] * v * v).sum())
        vcontext.setPositions(x)
        w = vcontext.getState(getEnergy=True).getPotentialEnergy()._value
        t[s] = st.getTime()._value
        kT[s] = mv2 / (3 * n - 3)
        # + Pi0 of the model's volume term U0(V), which exerts no force (0 without one)
        pressure[s] = (mv2 + w) / (3.0 * volume) + meta.get("volume_pressure", 0.0)
        potential[s] = st.getPotentialEnergy()._value
        ring.add(x)
        if args.save_positions:
            frames[s] = x
        if s % args.rdf_interval == 0:
            counts += rdf_counts(x, box, types, n_types, r_max, args.rdf_bins)
            n_rdf += 1
    wall = time.perf_counter() - started

    edges = np.linspace(0.0, r_max, args.rdf_bins + 1)
    shell = 4.0 * np.pi / 3.0 * (edges[1:] ** 3 - edges[:-1] ** 3)
    n_by_type = np.bincount(types, minlength=n_types).astype(float)
    pairs = np.outer(n_by_type, n_by_type)
    np.fill_diagonal(pairs, n_by_type * (n_by_type - 1) / 2)
    ideal = pairs[:, :, None] * shell / volume * max(n_rdf, 1)
    g = np.divide(counts, ideal, out=np.zeros_like(counts), where=ideal > 0)
    dt_sample = args.interval * integrator.getStepSize()
    msd = ring.curve()
    lag = np.arange(msd.size) * dt_sample
    lo, hi = int(0.2 * (msd.size - 1)), int(0.8 * (msd.size - 1))
    D = float(np.polyfit(lag[lo : hi + 1], msd[lo : hi + 1], 1)[0] / 6.0) if hi - lo >= 2 else None
    out = Path(args.out) if args.out else Path(f"{stem}.run.npz")
    np.savez(
        out, time=t, kT=kT, pressure=pressure, potential_energy=potential, positions=frames,
        box=box, types=types, rdf_r=0.5 * (edges[1:] + edges[:-1]), rdf_g=g, msd_lag=lag,
        msd=msd, wall_time=wall,
    )
    summary = {
        "platform": platform.getName(), "n_particles": n, "steps": args.steps,
        "wall_time_s": wall, "steps_per_s": (args.steps + args.equilibration) / wall,
        "kT": float(kT.mean()), "kT_target": meta["kT"], "pressure": float(pressure.mean()),
        "D": D, "out": str(out),
    }
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
'''

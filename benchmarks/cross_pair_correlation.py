"""What the pair memory kernel neglects: the cross-pair correlations ⟨δF_IJ(t)·δF_IK(0)⟩ of the
fluctuating pair forces on one bead (issue 15; docs/design.md §11.1, §11.6).

The fluctuating force on bead I is δF_I = Σ_J δF_IJ, δF_IJ = F_IJ − m(r_IJ) e_IJ (m the radial
mean pair force, as the Green–Kubo estimator takes it). Its autocorrelation splits into the
pair-diagonal part, the one the pair kernel K(r, t) models, and the cross part::

    C_full(t)  = (1/N) Σ_I ⟨δF_I(t)·δF_I(0)⟩
    C_diag(t)  = (1/N) Σ_I Σ_J ⟨δF_IJ(t)·δF_IJ(0)⟩          (pair identity kept over time)
    C_cross(t) = C_full(t) − C_diag(t)                       (kJ² mol⁻² nm⁻²)

A bead moving against fixed neighbours feels the friction β∫C/3 dt: the pair model's is that of
C_diag, the MD's that of C_full. The ratio R(t) = ∫₀ᵗ C_full / ∫₀ᵗ C_diag (printed at the
kernel's fit window, 0.15 ps, and at other lags) is then the factor by which the pair model
misjudges the single-bead friction: R < 1 (negative cross correlations, neighbours' forces
pulling against each other) means the pair kernel over-damps the bead. Errors: the scatter of
R over ``--blocks`` contiguous time blocks (std/√n).

Reproduce (a long-scene run; ~1 minute per 20 000 frames):
    nice -n 19 env NUMBA_NUM_THREADS=1 python benchmarks/cross_pair_correlation.py \\
        RUN/md/cg.h5md --frames 40000 --blocks 4
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from mzdpd.estimators.friction import GreenKuboFriction
from mzdpd.io.h5md import read_h5md, read_pair_forces

CHUNK = 500


def fluctuating_pair_forces(path: Path, frames: slice, cutoff: float):
    """δF_IJ of every bead pair (T, P, 3) (zero where the pair is beyond the recorded pairs),
    P = N(N−1)/2 in the order of np.triu_indices(N, 1), and the frame interval in ps."""
    traj = read_h5md(path, group="trajectory", frames=frames)
    pos, box, n = traj.position, traj.box, traj.position.shape[1]
    idx = np.arange(traj.n_frames)[:]
    gk = GreenKuboFriction(cutoff, 10, 1.0, 1)
    first = frames.start or 0
    chunks = [slice(a, min(a + CHUNK, idx.size)) for a in range(0, idx.size, CHUNK)]
    for c in chunks:
        pf = read_pair_forces(path, frames=slice(first + c.start, first + c.stop))
        gk.accumulate_mean_force(pf, pos[c], box[c])
    r_tab, m_tab = gk.mean_force_table()
    pair_index = np.full((n, n), -1, dtype=np.int64)
    iu, ju = np.triu_indices(n, 1)
    pair_index[iu, ju] = np.arange(iu.size)
    out = np.zeros((idx.size, iu.size, 3))
    for c in chunks:
        pf = read_pair_forces(path, frames=slice(first + c.start, first + c.stop))
        if not np.array_equal(pf.step, traj.step[c]):
            raise SystemExit(f"{path}: pair forces and positions are not stored at the same steps")
        frame = np.repeat(np.arange(pf.n_frames), np.diff(pf.offset)) + c.start
        i, j = pf.pairs[:, 0], pf.pairs[:, 1]
        d = pos[frame, i] - pos[frame, j]
        b = box[frame]
        d -= b * np.rint(d / b)
        r = np.linalg.norm(d, axis=1)
        e = d / np.where(r > 0, r, 1.0)[:, None]
        df = pf.values - np.interp(r, r_tab, m_tab)[:, None] * e
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        sign = np.where(i < j, 1.0, -1.0)[:, None]  # F_IJ on I; the pair's series is on lo
        out[frame, pair_index[lo, hi]] = sign * df
    dt = float(traj.time[1] - traj.time[0])
    return out, n, dt


def lag_sums(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Σ_t x(t + k)·x(t) / (T − k) summed over all but the first axis, k = 0 .. max_lag."""
    t = x.shape[0]
    flat = x.reshape(t, -1)
    return np.array(
        [np.einsum("ij,ij->", flat[k:], flat[: t - k]) / (t - k) for k in range(max_lag + 1)]
    )


def correlations(dfp: np.ndarray, n: int, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """(C_full, C_diag) per bead, (max_lag + 1,) each."""
    iu, ju = np.triu_indices(n, 1)
    bead = np.zeros((dfp.shape[0], n, 3))
    np.add.at(bead, (slice(None), iu), dfp)  # F_IJ on I
    np.add.at(bead, (slice(None), ju), -dfp)  # −F_IJ on J
    c_full = lag_sums(bead, max_lag) / n
    c_diag = 2.0 * lag_sums(dfp, max_lag) / n  # each pair's force acts on both of its beads
    return c_full, c_diag


def running_integral(c: np.ndarray, dt: float) -> np.ndarray:
    """∫₀^{t_k} c dt for k = 1 .. L − 1 (trapezoid rule), per row."""
    return np.cumsum(0.5 * (c[:, 1:] + c[:, :-1]) * dt, axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cg_h5md", type=Path)
    parser.add_argument("--frames", type=int, default=20000, help="frames used (from the start)")
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--cutoff", type=float, default=4.7, help="nm, the estimator's cutoff")
    parser.add_argument("--max-lag-ps", type=float, default=0.5)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    size = args.frames // args.blocks
    rows = []
    for b in range(args.blocks):
        dfp, n, dt = fluctuating_pair_forces(
            args.cg_h5md, slice(b * size, (b + 1) * size), args.cutoff
        )
        max_lag = round(args.max_lag_ps / dt)
        rows.append((*correlations(dfp, n, max_lag), dt))
    dt = rows[0][2]
    c_full = np.array([r[0] for r in rows])
    c_diag = np.array([r[1] for r in rows])
    t = np.arange(c_full.shape[1]) * dt
    ratio = running_integral(c_full, dt) / running_integral(c_diag, dt)
    mean, err = ratio.mean(0), ratio.std(0, ddof=1) / math.sqrt(args.blocks)
    zero = c_full[:, 0] / c_diag[:, 0]
    print(
        f"{args.cg_h5md}: {args.frames} frames ({args.frames * dt:.0f} ps) in {args.blocks} "
        f"blocks; C_full(0)/C_diag(0) = {zero.mean():.3f} ± "
        f"{zero.std(ddof=1) / math.sqrt(args.blocks):.3f}"
    )
    print("t (ps) | C_full/C_diag(t) | R(t) = ∫C_full/∫C_diag")
    out = {
        "t": t.tolist(),
        "ratio_mean": [1.0, *mean.tolist()],
        "ratio_error": [0.0, *err.tolist()],
    }
    for t_show in (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5):
        k = round(t_show / dt)
        if 1 <= k < t.size:
            inst = c_full[:, k] / c_diag[:, k]
            print(f"{t[k]:.3f} | {inst.mean():+.3f} | {mean[k - 1]:.3f} ± {err[k - 1]:.3f}")
            out[f"R({t[k]:.3g})"] = [float(mean[k - 1]), float(err[k - 1])]
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

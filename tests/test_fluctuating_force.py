"""The time-scale diagnostic sees the fluctuating bead force: the mean-force field
Σ_J m(r_IJ) e_IJ of the file's pair forces is removed from the bead forces first."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mzdpd.estimators.fluctuating_force import mean_force_field
from mzdpd.estimators.friction import GreenKuboWarning, timescale_separation
from mzdpd.io.h5md import H5MDWriter


def write_static_pairs(path, *, pair_forces=True, n_pairs=40, n_frames=800, dt=0.01, seed=4):
    """Bead pairs (2p, 2p + 1) at fixed distances r with pair force m(r) e + white noise
    (m(r) = 30 (1 − r) kJ mol⁻¹ nm⁻¹), bead forces Σ_J F_IJ, velocities an AR(1) series with a
    relaxation time of 20 frames (0.2 ps). The total force keeps its mean part forever (the
    structure does not move); the fluctuating force is white. Returns the exact mean-force
    field (T, N, 3)."""
    rng = np.random.default_rng(seed)
    n = 2 * n_pairs
    r = rng.uniform(0.2, 0.9, n_pairs)
    e = rng.normal(size=(n_pairs, 3))
    e /= np.linalg.norm(e, axis=1)[:, None]
    base = rng.uniform(0.0, 15.0, (n_pairs, 3))
    pos = np.empty((n, 3))
    pos[0::2], pos[1::2] = base + r[:, None] * e, base
    pairs = np.stack([np.arange(0, n, 2), np.arange(1, n, 2)], axis=1)
    mean_pair = (30.0 * (1.0 - r))[:, None] * e
    field = np.zeros((n, 3))
    field[0::2], field[1::2] = mean_pair, -mean_pair
    a = math.exp(-1.0 / 20.0)
    v = rng.normal(size=(n, 3))
    store = ("position", "velocity", "force")
    with H5MDWriter(
        path, n_particles=n, box=np.full(3, 30.0), group="trajectory", store=store
    ) as w:
        for t in range(n_frames):
            v = a * v + math.sqrt(1 - a * a) * rng.normal(size=v.shape)
            pair_force = mean_pair + 3.0 * rng.normal(size=mean_pair.shape)
            bead = np.zeros((n, 3))
            bead[0::2], bead[1::2] = pair_force, -pair_force
            w.append(10 * t, t * dt, pos, v, bead)
            if pair_forces:
                w.append_pair_forces(10 * t, t * dt, pairs, pair_force, r)
    return np.broadcast_to(field, (n_frames, n, 3))


def test_timescale_diagnostic_uses_the_fluctuating_force(tmp_path):
    """With the total force (the old definition) the force ACF never decays (its mean part is
    frozen): poor separation. The fluctuating force is white: τ_F = Δt/2, separated."""
    path = tmp_path / "cg.h5md"
    exact = write_static_pairs(path)
    ts = timescale_separation(path, max_lag=200, warn=False)
    assert ts.separated and ts.ratio < 0.1, ts.warnings
    assert ts.tau_force == pytest.approx(0.005, rel=0.2)  # white: half the first interval
    assert ts.force_acf[1] < 0.1
    with pytest.warns(GreenKuboWarning, match="force ACF has not decayed|poor time-scale"):
        total = timescale_separation(path, max_lag=200, mean_forces=np.zeros_like(exact))
    assert not total.separated
    # the field itself: m(r) from the recorded pair forces, per bead, against the exact one
    from mzdpd.io.h5md import read_h5md

    traj = read_h5md(path, group="trajectory")
    field = mean_force_field(path, traj.step, traj.position, traj.box)
    assert np.abs(field - exact).max() < 0.5  # of forces ~20 kJ/mol/nm; noise 3/√800 per bin


def test_file_without_pair_forces_says_so(tmp_path):
    path = tmp_path / "cg.h5md"
    write_static_pairs(path, pair_forces=False, n_frames=100)
    with pytest.warns(GreenKuboWarning, match="no pair_forces/: τ_F is that of the total"):
        timescale_separation(path, max_lag=40)

"""OpenMM systems of docs/design.md §3: the Grest–Kremer star melt and TraPPE-UA neopentane.

Units are OpenMM's (docs/design.md §1): nm, ps, amu, kJ/mol, K. The star melt is a reduced
Lennard-Jones scene with σ = 1 nm, ε = 1 kJ/mol, m = 1 amu, so τ = 1 ps and k_BT = 1 kJ/mol.

* :func:`build_star_melt` — a core bead with f arms of n beads per star. WCA between **all**
  bead pairs, bonded ones included, as an OpenMM ``NonbondedForce`` cut at r_c = 2^(1/6) σ
  (``CutoffPeriodic``, no dispersion correction, no switching, no exceptions); FENE bonds
  U = −½ k R0² ln(1 − (r/R0)²), k = 30 ε/σ², R0 = 1.5 σ, as a ``CustomBondForce`` (core–arm
  bonds too). ``NonbondedForce`` gives exactly the WCA forces but its energy lacks the +ε_ij
  shift of every pair inside the cutoff: :func:`model_potential_energy` and
  :meth:`MDSystem.potential_energy` add it (:func:`lj_shift_energy`).
* :func:`build_neopentane` — TraPPE-UA C(CH3)4 with rigid (constrained) bonds, harmonic
  angles, all intramolecular pairs excluded, LJ cut (not shifted) at 1.4 nm with
  Lorentz–Berthelot mixing and analytic tail corrections.
* :func:`nonbonded_parameters` — the per-atom LJ parameters, cutoff and exclusions the mapping
  stage needs to compute atom pair forces f_ij, read back from any OpenMM ``System`` (or its
  XML).

The pressure of these systems is :mod:`mzdpd.md.pressure` (finite-difference volume
derivative); :attr:`MDSystem.pressure_scaling` says which scaling each needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import openmm
import openmm.app
from scipy.spatial import cKDTree

from mzdpd import __version__
from mzdpd.mapping.nonbonded import NonbondedParameters, nonbonded_from_openmm
from mzdpd.units import BOLTZMANN_KJ_PER_MOL_K

__all__ = [
    "FENE_K",
    "FENE_R0",
    "WCA_CUTOFF",
    "MDSystem",
    "NonbondedParameters",
    "build_neopentane",
    "build_star_melt",
    "lj_shift_energy",
    "model_potential_energy",
    "nonbonded_parameters",
    "pairs_within",
]

#: WCA cutoff in units of σ: the minimum of the LJ potential, 2^(1/6).
WCA_CUTOFF = 2.0 ** (1.0 / 6.0)
#: FENE spring constant k in ε/σ² (Grest–Kremer).
FENE_K = 30.0
#: FENE maximum extension R0 in σ (Grest–Kremer).
FENE_R0 = 1.5
#: Energy expression of the FENE ``CustomBondForce`` (per-bond parameters ``k``, ``r0``).
FENE_EXPRESSION = "-0.5*k*r0^2*log(1-(r/r0)^2)"

_KJ = openmm.unit.kilojoule_per_mole
_NM = openmm.unit.nanometer

# TraPPE-UA neopentane (Martin & Siepmann 1998/1999).
_NEO_SIGMA_CH3 = 0.375  # nm
_NEO_EPS_CH3_K = 98.0  # K
_NEO_SIGMA_C = 0.640  # nm
_NEO_EPS_C_K = 0.5  # K
_NEO_BOND = 0.154  # nm
_NEO_ANGLE = math.acos(-1.0 / 3.0)  # rad: 109.4712°, TraPPE's 109.47° to its quoted precision
_NEO_K_THETA_K = 62500.0  # K/rad², U = ½ k_θ (θ − θ0)²
_NEO_MASS_CH3 = 15.035  # amu
_NEO_MASS_C = 12.011  # amu
_AVOGADRO = 6.02214076e23


# ---- parameters and containers -------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MDSystem:
    """An OpenMM System with everything the later stages need to know about it.

    Attributes:
        system: the ``openmm.System`` (box set as its default periodic box vectors).
        topology: ``openmm.app.Topology``, one chain and residue per molecule.
        positions: (N, 3) nm, initial and overlap-free; molecules whole (unwrapped), each
            molecule's first atom inside the box.
        box: (3,) nm, orthorhombic edges.
        masses: (N,) amu.
        molecule_of_atom: (N,) int64 molecule index, molecules contiguous.
        arm_of_atom: (N,) int64 arm index 0..f−1 within its star; −1 for cores and for atoms
            of non-star molecules.
        bonds: (M, 2) int64 bonded atom pairs (FENE bonds; the constrained bonds of neopentane).
        kT: k_BT of the state point in kJ/mol.
        kind: ``"star_melt"`` or ``"neopentane"``.
        nonbonded: :class:`NonbondedParameters` read back from ``system``.
        description: the build parameters (JSON-serialisable, for provenance).
    """

    system: openmm.System
    topology: openmm.app.Topology
    positions: np.ndarray
    box: np.ndarray
    masses: np.ndarray
    molecule_of_atom: np.ndarray
    arm_of_atom: np.ndarray
    bonds: np.ndarray
    kT: float
    kind: str
    nonbonded: NonbondedParameters
    description: dict

    @property
    def n_atoms(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_molecules(self) -> int:
        return int(self.molecule_of_atom.max()) + 1 if self.n_atoms else 0

    @property
    def volume(self) -> float:
        """Box volume in nm³."""
        return float(np.prod(self.box))

    @property
    def temperature(self) -> float:
        """Temperature of the state point in K, T = kT / k_B."""
        return self.kT / BOLTZMANN_KJ_PER_MOL_K

    @property
    def pressure_scaling(self) -> str:
        """Scaling for :mod:`mzdpd.md.pressure`: ``"molecular"`` with constraints (the
        constraint forces do no work when molecules move rigidly), else ``"atomic"``."""
        return "molecular" if self.system.getNumConstraints() else "atomic"

    def potential_energy(self, context: openmm.Context) -> float:
        """The model's potential energy in kJ/mol: OpenMM's plus the LJ shift when the model
        is shifted (WCA: +ε per pair inside the cutoff). See :func:`model_potential_energy`."""
        return model_potential_energy(context, self.nonbonded)


# ---- pair geometry -------------------------------------------------------------------------


def _orthorhombic(box) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64)
    if b.shape == (3, 3):
        if np.any(np.abs(b - np.diag(np.diag(b))) > 1e-12 * np.abs(b).max()):
            raise ValueError("only orthorhombic boxes are supported")
        b = np.diag(b).copy()
    if b.shape != (3,) or np.any(b <= 0):
        raise ValueError(f"box must be 3 positive edges, got {box!r}")
    return b


def _wrap(positions: np.ndarray, box: np.ndarray) -> np.ndarray:
    w = positions - box * np.floor(positions / box)
    return np.where(w >= box, w - box, w)  # x/L just below an integer can round up to L


def _minimum_image(d: np.ndarray, box: np.ndarray) -> np.ndarray:
    return d - box * np.round(d / box)


def pairs_within(
    positions: np.ndarray, box, cutoff: float, exclusions: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All atom pairs i < j closer than ``cutoff`` (nm, minimum image, orthorhombic box).

    Returns (i, j, d) with d = r_i − r_j (minimum image), pairs listed in ``exclusions``
    removed. Requires cutoff < min(box)/2, as OpenMM does.
    """
    box = _orthorhombic(box)
    x = np.asarray(positions, dtype=np.float64)
    if cutoff >= 0.5 * box.min():
        raise ValueError(f"cutoff {cutoff} nm must be below half the box {box.min()} nm")
    if x.shape[0] < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros((0, 3))
    tree = cKDTree(_wrap(x, box), boxsize=box)
    p = tree.query_pairs(cutoff, output_type="ndarray").astype(np.int64)
    if p.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros((0, 3))
    i, j = np.minimum(p[:, 0], p[:, 1]), np.maximum(p[:, 0], p[:, 1])
    if exclusions is not None and len(exclusions):
        n = x.shape[0]
        ex = np.sort(exclusions[:, 0].astype(np.int64) * n + exclusions[:, 1])
        key = i * n + j
        pos = np.searchsorted(ex, key)
        hit = ex[np.minimum(pos, ex.size - 1)] == key
        i, j = i[~hit], j[~hit]
    order = np.lexsort((j, i))
    i, j = i[order], j[order]
    d = _minimum_image(x[i] - x[j], box)
    inside = np.einsum("ij,ij->i", d, d) < cutoff * cutoff  # exact test in double precision
    return i[inside], j[inside], d[inside]


def lj_shift_energy(positions: np.ndarray, box, nonbonded: NonbondedParameters) -> float:
    """Σ over non-excluded pairs with r_ij < r_c of −U_ij(r_c), kJ/mol.

    Added to OpenMM's ``NonbondedForce`` energy it gives the energy of the cut-and-shifted
    potential, continuous at the cutoff. For WCA this is +ε_ij for every pair inside
    r_c = 2^(1/6) σ (zero for an ideal gas, ≈ 2 ε per bead in the ρ = 0.85 star melt).
    """
    i, j, _ = pairs_within(positions, box, nonbonded.cutoff, nonbonded.exclusions)
    return float(-nonbonded.pair_energy_at_cutoff(i, j).sum())


def _context_positions_box(context: openmm.Context) -> tuple[np.ndarray, np.ndarray]:
    state = context.getState(getPositions=True)
    x = state.getPositions(asNumpy=True).value_in_unit(_NM)
    box = state.getPeriodicBoxVectors(asNumpy=True).value_in_unit(_NM)
    return np.asarray(x, dtype=np.float64), _orthorhombic(box)


def model_potential_energy(context: openmm.Context, nonbonded: NonbondedParameters) -> float:
    """Potential energy of the model in kJ/mol: OpenMM's, plus :func:`lj_shift_energy` when
    ``nonbonded.shifted`` (WCA), so that pair energies vanish at the cutoff."""
    u = context.getState(getEnergy=True).getPotentialEnergy().value_in_unit(_KJ)
    if nonbonded.shifted:
        x, box = _context_positions_box(context)
        u += lj_shift_energy(x, box, nonbonded)
    return float(u)


# ---- read back from a System ---------------------------------------------------------------


def nonbonded_parameters(system: openmm.System | str) -> NonbondedParameters:
    """The LJ parameters of a System's ``NonbondedForce`` (an ``openmm.System`` or its XML):
    :func:`mzdpd.mapping.nonbonded.nonbonded_from_openmm`, which checks that the System is an
    uncharged, periodic, cut LJ (or WCA) without switching and with exclusions only."""
    if isinstance(system, str):
        system = openmm.XmlSerializer.deserialize(system)
    return nonbonded_from_openmm(system)


# ---- star melt -----------------------------------------------------------------------------


class _Grid:
    """Bead positions in a cell grid, to find the beads near a point (periodic box)."""

    def __init__(self, box: np.ndarray, reach: float, capacity: int):
        self.box = box
        self.n = np.maximum(1, np.floor(box / reach).astype(np.int64))
        self.use_cells = bool(np.all(self.n >= 3))
        self.cells: dict[tuple[int, int, int], list[int]] = {}
        self.x = np.empty((capacity, 3))
        self.count = 0

    def _cell(self, p: np.ndarray) -> tuple[int, int, int]:
        c = np.floor(_wrap(p, self.box) / self.box * self.n).astype(np.int64) % self.n
        return int(c[0]), int(c[1]), int(c[2])

    def add(self, p: np.ndarray) -> None:
        self.x[self.count] = p
        if self.use_cells:
            self.cells.setdefault(self._cell(p), []).append(self.count)
        self.count += 1

    def near(self, p: np.ndarray) -> np.ndarray:
        """Positions of all beads within ``reach`` of p (and possibly some farther)."""
        if not self.use_cells:
            return self.x[: self.count]
        cx, cy, cz = self._cell(p)
        nx, ny, nz = (int(v) for v in self.n)
        idx: list[int] = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    idx.extend(self.cells.get(((cx + dx) % nx, (cy + dy) % ny, (cz + dz) % nz), ()))
        return self.x[np.array(idx, dtype=np.int64)]


def _grow_stars(
    rng: np.random.Generator,
    n_stars: int,
    arms: int,
    beads_per_arm: int,
    box: np.ndarray,
    step: float,
    r_min: float,
    n_trials: int,
) -> np.ndarray:
    """Cores on a jittered cubic lattice; arms grown layer by layer (bead k of every arm of
    every star before bead k+1), each bead at distance ``step`` from its predecessor in a
    random direction: the first of ``n_trials`` directions whose nearest bead (of any star,
    minimum image) is at least ``r_min`` away, else the trial with the farthest nearest bead.
    Positions are returned in star order: core, then arm by arm, bead by bead outward."""
    per_star = 1 + arms * beads_per_arm
    n_lat = max(1, math.ceil(n_stars ** (1.0 / 3.0) - 1e-9))
    spacing = box / n_lat
    sites = np.sort(rng.permutation(n_lat**3)[:n_stars])
    lattice = np.stack([sites % n_lat, (sites // n_lat) % n_lat, sites // n_lat**2], axis=1)
    jitter = rng.uniform(-0.1, 0.1, size=(n_stars, 3))
    cores = (lattice + 0.5 + jitter) * spacing
    grid = _Grid(box, step + r_min, n_stars * per_star)
    x = np.empty((n_stars, per_star, 3))
    x[:, 0] = cores
    for c in cores:
        grid.add(c)
    for k in range(beads_per_arm):
        for s in range(n_stars):
            for a in range(arms):
                prev = x[s, 0] if k == 0 else x[s, 1 + a * beads_per_arm + k - 1]
                u = rng.normal(size=(n_trials, 3))
                trials = prev + step * u / np.linalg.norm(u, axis=1, keepdims=True)
                near = grid.near(prev)
                d = trials[:, None, :] - near[None, :, :]
                d = _minimum_image(d, box)
                dmin = np.sqrt(np.einsum("tnk,tnk->tn", d, d).min(axis=1))
                ok = np.flatnonzero(dmin >= r_min)
                pick = int(ok[0]) if ok.size else int(np.argmax(dmin))
                x[s, 1 + a * beads_per_arm + k] = trials[pick]
                grid.add(trials[pick])
    return x.reshape(-1, 3)


def _bond_forces(
    x: np.ndarray, box: np.ndarray, bonds: np.ndarray, k: float, r0: float
) -> tuple[np.ndarray, np.ndarray]:
    f = np.zeros_like(x)
    if len(bonds) == 0:
        return f, np.zeros(0)
    d = _minimum_image(x[bonds[:, 0]] - x[bonds[:, 1]], box)
    r2 = np.einsum("ij,ij->i", d, d)
    fd = (-k / (1.0 - r2 / r0**2))[:, None] * d  # force on the first atom
    np.add.at(f, bonds[:, 0], fd)
    np.add.at(f, bonds[:, 1], -fd)
    return f, np.sqrt(r2)


def _soft_forces(x, box, amplitude, rc, exclusions) -> np.ndarray:
    """U = A [1 + cos(π r / r_c)] for r < r_c (bounded: the LAMMPS ``soft`` push-off)."""
    f = np.zeros_like(x)
    i, j, d = pairs_within(x, box, rc, exclusions)
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    r = np.maximum(r, 1e-12)
    fd = (amplitude * math.pi / rc * np.sin(math.pi * r / rc) / r)[:, None] * d
    np.add.at(f, i, fd)
    np.add.at(f, j, -fd)
    return f


def _wca_forces(x, box, sigma, epsilon) -> tuple[np.ndarray, float]:
    f = np.zeros_like(x)
    i, j, d = pairs_within(x, box, WCA_CUTOFF * sigma)
    r2 = np.einsum("ij,ij->i", d, d)
    s6 = (sigma * sigma / r2) ** 3
    fd = (24.0 * epsilon * (2.0 * s6 * s6 - s6) / r2)[:, None] * d
    np.add.at(f, i, fd)
    np.add.at(f, j, -fd)
    return f, float(np.sqrt(r2.min())) if r2.size else math.inf


def _capped(dx: np.ndarray, cap: float) -> np.ndarray:
    n = np.linalg.norm(dx, axis=1, keepdims=True)
    return dx * np.minimum(1.0, cap / np.maximum(n, 1e-300))


def _push_off(
    x: np.ndarray,
    box: np.ndarray,
    bonds: np.ndarray,
    *,
    steps: int,
    amplitude: float,
    mobility: float,
    cap: float,
    bond_guard: float,
) -> tuple[np.ndarray, dict]:
    """Overdamped steepest descent with the soft repulsion ramped linearly from 0 to
    ``amplitude`` over the first half of ``steps`` between all pairs (bonded ones too, as
    the WCA of the model: FENE alone would collapse the bonds), FENE bonds on, each atom's
    move capped at ``cap``. A step that would stretch any bond beyond ``bond_guard`` is
    retried with half the step."""
    rc = WCA_CUTOFF
    retries = 0
    for t in range(steps):
        a = amplitude * min(1.0, (t + 1) / max(1, steps // 2))
        f = _soft_forces(x, box, a, rc, None) + _bond_forces(x, box, bonds, FENE_K, FENE_R0)[0]
        dx = _capped(mobility * f, cap)
        for _ in range(30):
            trial = x + dx
            _, r = _bond_forces(trial, box, bonds, FENE_K, FENE_R0)
            if r.size == 0 or r.max() < bond_guard:
                break
            dx *= 0.5
            retries += 1
        else:
            continue  # no acceptable move from here; keep x
        x = trial
    return x, {"steps": steps, "amplitude": amplitude, "cap": cap, "halvings": retries}


def _fire_minimise(
    x: np.ndarray,
    box: np.ndarray,
    bonds: np.ndarray,
    *,
    max_steps: int,
    f_tol: float,
    cap: float,
    bond_guard: float,
) -> tuple[np.ndarray, dict]:
    """FIRE (Bitzek et al. 2006, unit masses) on WCA (all pairs) + FENE, moves capped at
    ``cap``; a step that stretches a bond beyond ``bond_guard`` is undone and dt halved."""
    dt, dt_max, alpha0, n_min = 0.002, 0.02, 0.1, 5
    alpha, since_negative = alpha0, 0
    v = np.zeros_like(x)

    def forces(p):
        fw, _ = _wca_forces(p, box, 1.0, 1.0)
        return fw + _bond_forces(p, box, bonds, FENE_K, FENE_R0)[0]

    f = forces(x)
    step = 0
    fmax = float(np.sqrt(np.einsum("ij,ij->i", f, f).max()))
    while step < max_steps and fmax > f_tol:
        step += 1
        power = float(np.sum(f * v))  # numpy's pairwise sums, not BLAS: thread-independent
        if power > 0.0:
            vn, fn = math.sqrt(np.sum(v * v)), math.sqrt(np.sum(f * f))
            v = (1.0 - alpha) * v + alpha * vn * f / max(fn, 1e-300)
            if since_negative > n_min:
                dt, alpha = min(1.1 * dt, dt_max), 0.99 * alpha
            since_negative += 1
        else:
            v[:] = 0.0
            dt, alpha, since_negative = 0.5 * dt, alpha0, 0
        v = v + dt * f
        trial = x + _capped(dt * v, cap)
        _, r = _bond_forces(trial, box, bonds, FENE_K, FENE_R0)
        if r.size and r.max() >= bond_guard:
            v[:] = 0.0
            dt, alpha, since_negative = 0.5 * dt, alpha0, 0
            continue
        x = trial
        f = forces(x)
        fmax = float(np.sqrt(np.einsum("ij,ij->i", f, f).max()))
    return x, {"steps": step, "max_force": fmax, "f_tol": f_tol}


def _whole_first_atom_in_box(
    x: np.ndarray, box: np.ndarray, molecule_of_atom: np.ndarray, bonds: np.ndarray
) -> np.ndarray:
    """Make each molecule whole along its bonds (tree-ordered: every bond's second atom
    follows its first) and shift it so its first atom lies in the box."""
    x = x.copy()
    for a, b in bonds:  # bonds are listed parent → child in atom order
        x[b] = x[a] + _minimum_image(x[b] - x[a], box)
    first = np.searchsorted(molecule_of_atom, molecule_of_atom)  # index of each molecule's start
    shift = box * np.floor(x[first] / box)
    return x - shift


def _check_bonds(x: np.ndarray, box: np.ndarray, bonds: np.ndarray, stage: str) -> float:
    _, r = _bond_forces(x, box, bonds, FENE_K, FENE_R0)
    r_max = float(r.max()) if r.size else 0.0
    if not r_max < FENE_R0:
        raise RuntimeError(f"star melt build: a FENE bond reached {r_max:.4f} ≥ R0 {stage}")
    return r_max


def _openmm_energy(system: openmm.System, x: np.ndarray) -> float:
    ctx = openmm.Context(
        system, openmm.VerletIntegrator(0.001), openmm.Platform.getPlatformByName("Reference")
    )
    ctx.setPositions(x)
    return ctx.getState(getEnergy=True).getPotentialEnergy().value_in_unit(_KJ)


def build_star_melt(
    *,
    n_stars: int,
    arms: int = 12,
    beads_per_arm: int = 5,
    density: float = 0.85,
    kT: float = 1.0,
    seed: int,
) -> MDSystem:
    """A Grest–Kremer star-polymer melt (docs/design.md §3), reduced LJ units σ = 1 nm,
    ε = 1 kJ/mol, m = 1 amu (τ = 1 ps).

    Each star is a core bead and ``arms`` arms of ``beads_per_arm`` beads (atoms: core first,
    then arm by arm outward; ``arms=0`` gives a plain WCA fluid). Cubic box
    L = (N/ρ)^(1/3) for N = n_stars (1 + f n) beads at bead number density ``density`` (σ⁻³).

    Force field: WCA U = 4ε[(σ/r)^12 − (σ/r)^6] + ε for r < 2^(1/6) σ between all pairs, bonded
    ones included (``NonbondedForce``, ``CutoffPeriodic``, no dispersion correction, no
    switching, no exceptions; OpenMM's energy lacks the +ε: use
    :meth:`MDSystem.potential_energy`); FENE U = −½ k R0² ln(1 − (r/R0)²), k = 30 ε/σ²,
    R0 = 1.5 σ (``CustomBondForce``, periodic) on core–arm and arm–arm bonds.

    Build (seeded ``numpy.random.Generator``; same seed → bit-identical positions): cores on a
    jittered cubic lattice, arms grown as self-avoiding-ish random walks of step 0.97 σ in the
    final box (:func:`_grow_stars`); then a soft push-off A[1 + cos(πr/r_c)], A ramped 0 → 60 ε,
    by capped steepest descent (0.05 σ per step), and a FIRE minimisation of WCA + FENE until
    every atom's force is below 20 ε/σ. No move may stretch a bond beyond 0.95 R0; the build
    raises ``RuntimeError`` if any bond ends ≥ R0, any pair ends closer than 0.8 σ, or the
    OpenMM energy is not finite. ``kT`` only sets :attr:`MDSystem.kT`.
    """
    if n_stars < 1 or arms < 0 or beads_per_arm < 0 or density <= 0 or kT <= 0:
        raise ValueError("need n_stars ≥ 1, arms ≥ 0, beads_per_arm ≥ 0, density > 0, kT > 0")
    if arms == 0 or beads_per_arm == 0:
        arms, beads_per_arm = 0, 0
    per_star = 1 + arms * beads_per_arm
    n = n_stars * per_star
    length = (n / density) ** (1.0 / 3.0)
    box = np.full(3, length)
    if length <= 2.0 * FENE_R0:
        raise ValueError(f"box {length:.3f} σ too small: must exceed 2 R0 = {2 * FENE_R0} σ")
    rng = np.random.default_rng(seed)
    step, r_min, n_trials = 0.97, 0.8, 64

    molecule = np.repeat(np.arange(n_stars, dtype=np.int64), per_star)
    arm_local = np.concatenate([[-1], np.repeat(np.arange(arms), beads_per_arm)])
    arm_of_atom = np.tile(arm_local, n_stars).astype(np.int64)
    bonds_star = []
    for a in range(arms):
        prev = 0
        for k in range(beads_per_arm):
            me = 1 + a * beads_per_arm + k
            bonds_star.append((prev, me))
            prev = me
    bs = np.array(bonds_star, dtype=np.int64).reshape(-1, 2)
    bonds = (bs[None, :, :] + per_star * np.arange(n_stars)[:, None, None]).reshape(-1, 2)

    x = _grow_stars(rng, n_stars, arms, beads_per_arm, box, step, r_min, n_trials)
    grown_min = _min_distance(x, box)
    x, push = _push_off(
        x, box, bonds, steps=400, amplitude=60.0, mobility=2e-3, cap=0.05,
        bond_guard=0.95 * FENE_R0,
    )  # fmt: skip
    push["bond_max"] = _check_bonds(x, box, bonds, "after the soft push-off")
    push["min_distance"] = _min_distance(x, box)
    x, fire = _fire_minimise(
        x, box, bonds, max_steps=5000, f_tol=20.0, cap=0.05, bond_guard=0.95 * FENE_R0
    )
    fire["bond_max"] = _check_bonds(x, box, bonds, "after the WCA minimisation")
    fire["min_distance"] = _min_distance(x, box)
    if fire["min_distance"] < 0.8:
        raise RuntimeError(
            f"star melt build: closest pair {fire['min_distance']:.3f} σ < 0.8 σ after "
            "minimisation; try another seed or a lower density"
        )
    x = _whole_first_atom_in_box(x, box, molecule, bonds)

    system = openmm.System()
    system.setDefaultPeriodicBoxVectors(
        openmm.Vec3(length, 0, 0), openmm.Vec3(0, length, 0), openmm.Vec3(0, 0, length)
    )
    for _ in range(n):
        system.addParticle(1.0)
    nb = openmm.NonbondedForce()
    nb.setNonbondedMethod(openmm.NonbondedForce.CutoffPeriodic)
    nb.setCutoffDistance(WCA_CUTOFF)
    nb.setUseDispersionCorrection(False)
    nb.setUseSwitchingFunction(False)
    for _ in range(n):
        nb.addParticle(0.0, 1.0, 1.0)
    system.addForce(nb)
    fene = openmm.CustomBondForce(FENE_EXPRESSION)
    fene.addPerBondParameter("k")
    fene.addPerBondParameter("r0")
    fene.setUsesPeriodicBoundaryConditions(True)
    for a, b in bonds:
        fene.addBond(int(a), int(b), [FENE_K, FENE_R0])
    system.addForce(fene)

    topology = openmm.app.Topology()
    topology.setPeriodicBoxVectors(system.getDefaultPeriodicBoxVectors())
    atoms = []
    for _ in range(n_stars):
        chain = topology.addChain()
        res = topology.addResidue("STAR", chain)
        for k in range(per_star):
            atoms.append(topology.addAtom("CORE" if k == 0 else "B", None, res))
    for a, b in bonds:
        topology.addBond(atoms[a], atoms[b])

    energy = _openmm_energy(system, x)
    if not math.isfinite(energy):
        raise RuntimeError(f"star melt build: OpenMM energy {energy} is not finite")
    description = {
        "kind": "star_melt",
        "n_stars": n_stars,
        "arms": arms,
        "beads_per_arm": beads_per_arm,
        "density": density,
        "kT": kT,
        "seed": seed,
        "n_atoms": n,
        "box": [length] * 3,
        "units": "sigma = 1 nm, epsilon = 1 kJ/mol, m = 1 amu",
        "wca": {"sigma": 1.0, "epsilon": 1.0, "cutoff": WCA_CUTOFF, "all_pairs": True},
        "fene": {"k": FENE_K, "r0": FENE_R0},
        "build": {
            "walk_step": step,
            "walk_r_min": r_min,
            "walk_trials": n_trials,
            "grown_min_distance": grown_min,
            "push_off": push,
            "fire": fire,
            "openmm_energy": energy,
        },
        "mzdpd_version": __version__,
        "openmm_version": openmm.__version__,
    }
    return MDSystem(
        system=system,
        topology=topology,
        positions=x,
        box=box,
        masses=np.ones(n),
        molecule_of_atom=molecule,
        arm_of_atom=arm_of_atom,
        bonds=bonds,
        kT=float(kT),
        kind="star_melt",
        nonbonded=nonbonded_parameters(system),
        description=description,
    )


def _min_distance(x: np.ndarray, box: np.ndarray, reach: float = 1.2) -> float:
    i, _, d = pairs_within(x, box, min(reach, 0.499 * box.min()))
    return float(np.sqrt(np.einsum("ij,ij->i", d, d).min())) if i.size else math.inf


# ---- neopentane ----------------------------------------------------------------------------


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (from a random unit quaternion)."""
    q = rng.normal(size=4)
    w, a, b, c = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)],
            [2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)],
            [2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)],
        ]
    )


def _lattice_sites(rng: np.random.Generator, n: int, length: float) -> tuple[str, int, np.ndarray]:
    """n sites of the sc, bcc or fcc lattice filling a cubic box of edge ``length`` whose
    nearest-neighbour distance is the largest (random vacancies when the lattice has more)."""
    bases = {
        "sc": (np.zeros((1, 3)), 1.0),
        "bcc": (np.array([[0, 0, 0], [0.5, 0.5, 0.5]]), math.sqrt(3.0) / 2.0),
        "fcc": (np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]]),
                1.0 / math.sqrt(2.0)),
    }  # fmt: skip
    best = None
    for name, (basis, nn) in bases.items():
        k = max(1, math.ceil((n / len(basis)) ** (1.0 / 3.0) - 1e-9))
        spacing = nn * length / k
        if best is None or spacing > best[0] + 1e-12:
            best = (spacing, name, k, basis)
    _, name, k, basis = best
    cells = np.stack(np.meshgrid(np.arange(k), np.arange(k), np.arange(k), indexing="ij"), -1)
    sites = (cells.reshape(-1, 1, 3) + basis[None] + 0.25).reshape(-1, 3) * (length / k)
    return name, k, sites[np.sort(rng.permutation(len(sites))[:n])]


def build_neopentane(
    *,
    n_molecules: int,
    temperature: float,
    density_kg_m3: float,
    seed: int,
    cutoff: float = 1.4,
) -> MDSystem:
    """A liquid of TraPPE-UA neopentane C(CH3)4 (atoms per molecule: C, then 4 CH3).

    Force field: LJ σ_CH3 = 0.375 nm, ε_CH3/k_B = 98 K; σ_C = 0.64 nm, ε_C/k_B = 0.5 K;
    Lorentz–Berthelot mixing; cut at ``cutoff`` (nm), **not** shifted, with OpenMM's analytic
    dispersion (tail) correction on for energy and pressure, as TraPPE is parametrised
    (``NonbondedForce``, ``CutoffPeriodic``, no switching). C–CH3 bonds are **constraints** at
    0.154 nm (TraPPE bonds are fixed; use :attr:`MDSystem.pressure_scaling` = ``"molecular"``
    for the pressure). CH3–C–CH3 angles: ``HarmonicAngleForce`` U = ½ k_θ (θ − θ0)² with
    θ0 = arccos(−1/3) = 109.47° and k_θ = 62500 K × k_B = 519.65 kJ/mol/rad². All
    intramolecular pairs are 1-2 or 1-3 and are excluded (zero-ε exceptions). Masses
    CH3 15.035, C 12.011 amu (72.151 g/mol per molecule).

    Placement (seeded): centres on the simple cubic, bcc or fcc lattice with the fewest
    k³, 2k³ or 4k³ ≥ ``n_molecules`` sites whose nearest-neighbour distance in the box is the
    largest (``n_molecules`` sites chosen at random), each molecule rotated at random; an
    orientation is redrawn (up to 200 times, then the best kept) until every intermolecular
    CH3–CH3 distance is ≥ 0.85 σ_CH3. ``density_kg_m3`` is the mass density in kg/m³
    (e.g. ≈ 590 for the liquid at 273 K and 1 bar); ``temperature`` in K sets
    :attr:`MDSystem.kT`.
    """
    if n_molecules < 1 or temperature <= 0 or density_kg_m3 <= 0 or cutoff <= 0:
        raise ValueError("need n_molecules ≥ 1, temperature > 0, density_kg_m3 > 0, cutoff > 0")
    mass_mol = _NEO_MASS_C + 4 * _NEO_MASS_CH3  # g/mol
    volume = n_molecules * mass_mol / (density_kg_m3 * _AVOGADRO) * 1e24  # nm³
    length = volume ** (1.0 / 3.0)
    if cutoff >= 0.5 * length:
        raise ValueError(
            f"box {length:.3f} nm is too small for the cutoff {cutoff} nm "
            f"(need > 2 × cutoff): use more molecules"
        )
    box = np.full(3, length)
    rng = np.random.default_rng(seed)

    lattice, k, centres = _lattice_sites(rng, n_molecules, length)
    tetra = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / math.sqrt(3.0)
    arms = tetra * _NEO_BOND
    d_min = 0.85 * _NEO_SIGMA_CH3
    methyls = np.empty((n_molecules, 4, 3))
    worst = math.inf
    for m in range(n_molecules):
        placed = methyls[:m].reshape(-1, 3)
        best, best_d = None, -1.0
        for _ in range(200):
            trial = centres[m] + arms @ _random_rotation(rng).T
            if placed.shape[0] == 0:
                best, best_d = trial, math.inf
                break
            d = _minimum_image(trial[:, None, :] - placed[None, :, :], box)
            dm = float(np.sqrt(np.einsum("ijk,ijk->ij", d, d).min()))
            if dm > best_d:
                best, best_d = trial, dm
            if dm >= d_min:
                break
        methyls[m] = best
        worst = min(worst, best_d)
    x = np.concatenate([centres[:, None, :], methyls], axis=1).reshape(-1, 3)
    n = 5 * n_molecules

    masses = np.tile([_NEO_MASS_C] + [_NEO_MASS_CH3] * 4, n_molecules).astype(np.float64)
    molecule = np.repeat(np.arange(n_molecules, dtype=np.int64), 5)
    base = 5 * np.arange(n_molecules, dtype=np.int64)
    bonds = np.stack(
        [np.repeat(base, 4), (base[:, None] + np.arange(1, 5)[None, :]).reshape(-1)], axis=1
    )
    kB = BOLTZMANN_KJ_PER_MOL_K
    system = openmm.System()
    system.setDefaultPeriodicBoxVectors(
        openmm.Vec3(length, 0, 0), openmm.Vec3(0, length, 0), openmm.Vec3(0, 0, length)
    )
    for mass in masses:
        system.addParticle(float(mass))
    nb = openmm.NonbondedForce()
    nb.setNonbondedMethod(openmm.NonbondedForce.CutoffPeriodic)
    nb.setCutoffDistance(cutoff)
    nb.setUseDispersionCorrection(True)
    nb.setUseSwitchingFunction(False)
    angles = openmm.HarmonicAngleForce()
    angles.setUsesPeriodicBoundaryConditions(False)
    k_theta = _NEO_K_THETA_K * kB
    for m in range(n_molecules):
        c = 5 * m
        nb.addParticle(0.0, _NEO_SIGMA_C, _NEO_EPS_C_K * kB)
        for _ in range(4):
            nb.addParticle(0.0, _NEO_SIGMA_CH3, _NEO_EPS_CH3_K * kB)
        for a in range(1, 5):
            system.addConstraint(c, c + a, _NEO_BOND)
        for a in range(5):
            for b in range(a + 1, 5):
                nb.addException(c + a, c + b, 0.0, 1.0, 0.0)
        for a in range(1, 5):
            for b in range(a + 1, 5):
                angles.addAngle(c + a, c, c + b, _NEO_ANGLE, k_theta)
    system.addForce(nb)
    system.addForce(angles)

    topology = openmm.app.Topology()
    topology.setPeriodicBoxVectors(system.getDefaultPeriodicBoxVectors())
    carbon = openmm.app.Element.getBySymbol("C")
    for _ in range(n_molecules):
        chain = topology.addChain()
        res = topology.addResidue("NEO", chain)
        c = topology.addAtom("C", carbon, res)
        for a in range(4):
            topology.addBond(c, topology.addAtom(f"CM{a + 1}", carbon, res))

    x = _whole_first_atom_in_box(x, box, molecule, bonds)
    description = {
        "kind": "neopentane",
        "model": "TraPPE-UA",
        "n_molecules": n_molecules,
        "temperature": temperature,
        "density_kg_m3": density_kg_m3,
        "seed": seed,
        "n_atoms": n,
        "box": [length] * 3,
        "cutoff": cutoff,
        "shifted": False,
        "dispersion_correction": True,
        "bonds": "constraints",
        "bond_length": _NEO_BOND,
        "angle_deg": math.degrees(_NEO_ANGLE),
        "k_theta_kJ_mol_rad2": k_theta,
        "sigma": {"C": _NEO_SIGMA_C, "CH3": _NEO_SIGMA_CH3},
        "epsilon_K": {"C": _NEO_EPS_C_K, "CH3": _NEO_EPS_CH3_K},
        "masses": {"C": _NEO_MASS_C, "CH3": _NEO_MASS_CH3},
        "build": {"lattice": lattice, "cells": k, "min_ch3_distance": worst, "target": d_min},
        "mzdpd_version": __version__,
        "openmm_version": openmm.__version__,
    }
    return MDSystem(
        system=system,
        topology=topology,
        positions=x,
        box=box,
        masses=masses,
        molecule_of_atom=molecule,
        arm_of_atom=np.full(n, -1, dtype=np.int64),
        bonds=bonds,
        kT=float(kB * temperature),
        kind="neopentane",
        nonbonded=nonbonded_parameters(system),
        description=description,
    )

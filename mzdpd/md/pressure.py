"""Virial pressure of an OpenMM System by a finite-difference volume derivative.

OpenMM reports no virial, so the pressure is the thermodynamic one,

    P = P_kin − ∂U/∂V,   ∂U/∂V ≈ [U(V(1+δ)) − U(V(1−δ))] / (2 δ V),

with the configuration scaled affinely with the box: every atom (``scaling="atomic"``:
r_i → λ r_i) or every molecule's centre of mass, the molecule moved rigidly
(``scaling="molecular"``: r_i → r_i + (λ − 1) R_I), λ = (1 ± δ)^(1/3). Atomic scaling is the
atomic virial, right for flexible models (the WCA/FENE star melt); with constraints the
constraint forces would need their own virial, so a constrained System needs molecular
scaling (neopentane), for which the intramolecular forces do no work. P_kin is 2 K/(3V) with K
the kinetic energy of the atoms (atomic) or of the molecular centres of mass (molecular), or
n k_BT / V with n atoms or molecules when ``kT`` is given. All in kJ/mol/nm³
(1 kJ/mol/nm³ = 16.6054 bar).

Details that make the estimate exact to round-off:

* U is OpenMM's energy plus :func:`~mzdpd.md.systems.lj_shift_energy`: the LJ pair energies
  shifted to zero at the cutoff, so U is continuous. OpenMM's own cut LJ energy jumps by
  U_ij(r_c) whenever a pair crosses r_c between the two volumes (by ε for WCA, whose cutoff is
  at the minimum), which would add spikes of U_ij(r_c)/(2δV) to single samples.
* For a shifted model (WCA) that is the whole story. For an unshifted LJ cut (neopentane) the
  volume derivative of the truncated energy also has the impulsive term of the step at r_c,
  whose mean (g(r_c) = 1) is added analytically: P_imp = (4π r_c³ / 3V²) Σ_pairs U_ij(r_c)
  over all non-excluded unordered pairs i < j, i.e. (2π/3) ρ² r_c³ U(r_c) for one species.
  (Under r → λr the pairs within r_c are those with r < r_c/λ; with g(r_c) = 1 their expected
  number is N_pairs (4π/3) r_c³ / V, whose −∂/∂V times U(r_c) is the term.) Together with
  the V-dependence of OpenMM's dispersion correction (in U when it is on) this is the usual
  tail-corrected virial pressure.
* The energies are evaluated in double precision: by default in a private Reference-platform
  Context (the caller's Context is not touched), or, with ``in_place=True``, in the caller's
  Context, whose positions and box are restored afterwards (velocities are not touched).
* δ = 1e-5: the central difference has a truncation error ≈ (4δ)²/6 ≈ 3·10⁻¹⁰ relative for
  an r⁻¹² repulsion, and the double-precision round-off of U (|U| ~ 10⁴–10⁵ kJ/mol) gives
  ~10⁻¹¹ relative (the star melt: FD and the pair virial Σ r_ij·f_ij agree to 10⁻⁹). For an
  unshifted LJ cut the force jumps by −U'_ij(r_c) at the cutoff, a kink of the shifted U that
  leaves an O(δ) error: 2·10⁻⁶ relative for neopentane at δ = 10⁻⁵. All far below the
  statistical error. Single-precision energies (the CPU platform) would need δ ≈ 10⁻³.
"""

from __future__ import annotations

import math

import numpy as np
import openmm

from mzdpd.md.systems import (
    MDSystem,
    NonbondedParameters,
    _orthorhombic,
    lj_shift_energy,
    nonbonded_parameters,
)

__all__ = ["VirialPressure", "virial_pressure"]

_KJ = openmm.unit.kilojoule_per_mole
_NM = openmm.unit.nanometer
_NM_PS = openmm.unit.nanometer / openmm.unit.picosecond
_SCALINGS = ("atomic", "molecular")


def _has_lj(system: openmm.System) -> bool:
    return any(
        isinstance(system.getForce(k), openmm.NonbondedForce) for k in range(system.getNumForces())
    )


def _impulsive_coefficient(nb: NonbondedParameters) -> float:
    """C with P_imp = C / V²: (4π r_c³/3) Σ_{i<j, not excluded} U_ij(r_c), by atom class."""
    params = np.stack([nb.sigma, nb.epsilon], axis=1)
    classes, inverse, counts = np.unique(params, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    total = 0.0
    for a in range(len(classes)):
        for b in range(a, len(classes)):
            n_pairs = counts[a] * (counts[a] - 1) / 2 if a == b else counts[a] * counts[b]
            s = 0.5 * (classes[a, 0] + classes[b, 0])
            e = math.sqrt(classes[a, 1] * classes[b, 1])
            x6 = (s / nb.cutoff) ** 6
            total += n_pairs * 4.0 * e * (x6 * x6 - x6)
    if len(nb.exclusions):
        total -= float(nb.pair_energy_at_cutoff(nb.exclusions[:, 0], nb.exclusions[:, 1]).sum())
    return 4.0 * math.pi * nb.cutoff**3 / 3.0 * total


class VirialPressure:
    """Finite-difference virial pressure of a System (see the module docstring).

    Build it once and call it on many configurations (:meth:`__call__`, :meth:`from_context`);
    it owns a Reference-platform (double-precision) Context of a copy of ``system``.

    Args:
        system: the ``openmm.System``.
        scaling: ``"atomic"`` or ``"molecular"`` (required with constraints).
        molecule_of_atom: (N,) molecule index per atom, needed for ``"molecular"``.
        delta: relative volume change δ.
        nonbonded: the System's :class:`~mzdpd.md.systems.NonbondedParameters` (read from
            ``system`` when None and it has a ``NonbondedForce``).
        platform: OpenMM platform of the private Context; keep ``"Reference"`` (double).
    """

    def __init__(
        self,
        system: openmm.System,
        *,
        scaling: str = "atomic",
        molecule_of_atom: np.ndarray | None = None,
        delta: float = 1e-5,
        nonbonded: NonbondedParameters | None = None,
        platform: str = "Reference",
    ):
        if scaling not in _SCALINGS:
            raise ValueError(f"scaling must be one of {_SCALINGS}, got {scaling!r}")
        if scaling == "atomic" and system.getNumConstraints():
            raise ValueError(
                "the System has constraints: atomic scaling would miss the constraint virial; "
                'use scaling="molecular" with molecule_of_atom'
            )
        if not 0.0 < delta < 0.1:
            raise ValueError(f"delta must be in (0, 0.1), got {delta}")
        n = system.getNumParticles()
        self.masses = np.array(
            [system.getParticleMass(i).value_in_unit(openmm.unit.dalton) for i in range(n)]
        )
        self.scaling = scaling
        self.delta = float(delta)
        if scaling == "molecular":
            if molecule_of_atom is None:
                raise ValueError('scaling="molecular" needs molecule_of_atom')
            mol = np.asarray(molecule_of_atom, dtype=np.int64)
            if mol.shape != (n,):
                raise ValueError(f"molecule_of_atom has shape {mol.shape}, expected ({n},)")
            _, self._mol = np.unique(mol, return_inverse=True)
            self._mol = self._mol.reshape(-1)
            self.n_molecules = int(self._mol.max()) + 1
            self._mol_mass = np.bincount(self._mol, self.masses, self.n_molecules)
            self._first = np.full(self.n_molecules, n, dtype=np.int64)
            np.minimum.at(self._first, self._mol, np.arange(n))
        if nonbonded is None and _has_lj(system):
            nonbonded = nonbonded_parameters(system)
        self.nonbonded = nonbonded
        self._impulsive = (
            _impulsive_coefficient(nonbonded)
            if nonbonded is not None and not nonbonded.shifted
            else 0.0
        )
        self._system = openmm.XmlSerializer.clone(system)
        self._context = openmm.Context(
            self._system,
            openmm.VerletIntegrator(0.001),
            openmm.Platform.getPlatformByName(platform),
        )

    @classmethod
    def for_system(cls, md: MDSystem, *, delta: float = 1e-5) -> VirialPressure:
        """The estimator with the scaling an :class:`~mzdpd.md.systems.MDSystem` needs."""
        return cls(
            md.system,
            scaling=md.pressure_scaling,
            molecule_of_atom=md.molecule_of_atom,
            delta=delta,
            nonbonded=md.nonbonded,
        )

    # -- pieces --------------------------------------------------------------------------------

    def _whole(self, x: np.ndarray, box: np.ndarray) -> np.ndarray:
        """Molecules made whole around their first atom (minimum image)."""
        ref = x[self._first][self._mol]
        return ref + (x - ref) - box * np.round((x - ref) / box)

    def _com(self, x: np.ndarray) -> np.ndarray:
        com = np.zeros((self.n_molecules, 3))
        np.add.at(com, self._mol, self.masses[:, None] * x)
        return com / self._mol_mass[:, None]

    def _scaled(self, x: np.ndarray, box: np.ndarray, lam: float) -> np.ndarray:
        if self.scaling == "atomic":
            return lam * x
        whole = self._whole(x, box)
        return whole + (lam - 1.0) * self._com(whole)[self._mol]

    def _energy(self, context: openmm.Context, x: np.ndarray, box: np.ndarray) -> float:
        context.setPeriodicBoxVectors(
            openmm.Vec3(box[0], 0, 0), openmm.Vec3(0, box[1], 0), openmm.Vec3(0, 0, box[2])
        )
        context.setPositions(x)
        u = context.getState(getEnergy=True).getPotentialEnergy().value_in_unit(_KJ)
        if self.nonbonded is not None:
            u += lj_shift_energy(x, box, self.nonbonded)
        return u

    def _configurational(self, context: openmm.Context, x: np.ndarray, box: np.ndarray) -> float:
        volume = float(np.prod(box))
        u = []
        for sign in (1.0, -1.0):
            lam = (1.0 + sign * self.delta) ** (1.0 / 3.0)
            u.append(self._energy(context, self._scaled(x, box, lam), lam * box))
        return -(u[0] - u[1]) / (2.0 * self.delta * volume) + self._impulsive / volume**2

    @property
    def impulsive_coefficient(self) -> float:
        """C of the impulsive cutoff term P_imp = C / V² (kJ/mol·nm³; 0 for a shifted model)."""
        return float(self._impulsive)

    def configurational(self, positions: np.ndarray, box) -> float:
        """−∂U/∂V (plus the impulsive cutoff term for unshifted LJ) in kJ/mol/nm³."""
        x = np.asarray(positions, dtype=np.float64)
        return self._configurational(self._context, x, _orthorhombic(box))

    def kinetic(self, velocities: np.ndarray, box, kT: float | None = None) -> float:
        """2K/(3V) from atom velocities (nm/ps): atom K, or molecular centre-of-mass K; or
        n kT / V when ``kT`` (kJ/mol) is given."""
        volume = float(np.prod(_orthorhombic(box)))
        if kT is not None:
            n = self.masses.size if self.scaling == "atomic" else self.n_molecules
            return n * kT / volume
        v = np.asarray(velocities, dtype=np.float64)
        if self.scaling == "atomic":
            twice_k = float(np.sum(self.masses[:, None] * v * v))
        else:
            p = np.zeros((self.n_molecules, 3))
            np.add.at(p, self._mol, self.masses[:, None] * v)
            twice_k = float(np.sum(p * p / self._mol_mass[:, None]))
        return twice_k / (3.0 * volume)

    # -- the estimate --------------------------------------------------------------------------

    def __call__(
        self,
        positions: np.ndarray,
        box,
        *,
        velocities: np.ndarray | None = None,
        kT: float | None = None,
    ) -> float:
        """P in kJ/mol/nm³ of a configuration; give ``velocities`` or ``kT``."""
        if velocities is None and kT is None:
            raise ValueError("give velocities or kT for the kinetic term")
        return self.kinetic(velocities, box, kT) + self.configurational(positions, box)

    def from_context(
        self, context: openmm.Context, *, kT: float | None = None, in_place: bool = False
    ) -> float:
        """P of a Context's current state, kJ/mol/nm³.

        The atomic kinetic term is the State's kinetic energy (for OpenMM's leapfrog
        integrators an on-step estimate); the molecular one uses the State's velocities
        (half a step behind for leapfrog integrators: give ``kT`` to use n kT/V instead).
        ``in_place=True`` evaluates the energies in ``context`` itself and restores its
        positions and box (exact only if its platform computes energies in double precision).
        """
        state = context.getState(getPositions=True, getVelocities=True, getEnergy=True)
        x = np.asarray(state.getPositions(asNumpy=True).value_in_unit(_NM), dtype=np.float64)
        vectors = state.getPeriodicBoxVectors()
        box = _orthorhombic(state.getPeriodicBoxVectors(asNumpy=True).value_in_unit(_NM))
        if kT is None and self.scaling == "atomic":
            k = state.getKineticEnergy().value_in_unit(_KJ)
            kinetic = 2.0 * k / (3.0 * float(np.prod(box)))
        else:
            v = state.getVelocities(asNumpy=True).value_in_unit(_NM_PS)
            kinetic = self.kinetic(v, box, kT)
        if not in_place:
            return kinetic + self._configurational(self._context, x, box)
        try:
            return kinetic + self._configurational(context, x, box)
        finally:
            context.setPeriodicBoxVectors(*vectors)
            context.setPositions(state.getPositions())


def virial_pressure(
    context: openmm.Context,
    *,
    scaling: str = "atomic",
    molecule_of_atom: np.ndarray | None = None,
    kT: float | None = None,
    delta: float = 1e-5,
    nonbonded: NonbondedParameters | None = None,
    in_place: bool = False,
) -> float:
    """Virial pressure (kJ/mol/nm³) of a Context's current state: P = P_kin − ∂U/∂V by a
    central finite difference in the volume with relative step ``delta`` (module docstring).

    ``scaling="atomic"`` scales all atom positions, ``"molecular"`` the molecular centres of
    mass (needs ``molecule_of_atom``; required with constraints). ``kT`` (kJ/mol) replaces the
    instantaneous kinetic term by n kT / V. By default the energies come from a one-off
    double-precision Reference Context (the caller's is untouched; for repeated sampling
    build a :class:`VirialPressure` once); ``in_place=True`` uses ``context`` and restores it.
    """
    est = VirialPressure(
        context.getSystem(),
        scaling=scaling,
        molecule_of_atom=molecule_of_atom,
        delta=delta,
        nonbonded=nonbonded,
    )
    return est.from_context(context, kT=kT, in_place=in_place)

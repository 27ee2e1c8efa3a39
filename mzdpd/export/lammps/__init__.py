"""Export a CG model to LAMMPS and read back what LAMMPS wrote (issue 7; docs/design.md §2, §6).

:func:`export_lammps` writes one directory that LAMMPS runs as it stands::

    in.mzdpd        input script: units, pair/bond styles with every coefficient, integrator,
                    thermo and the output below
    data.mzdpd      data file: box, masses, atoms (wrapped positions with image flags, molecule
                    ids), velocities, bonds
    pair.table      ``pair_style table`` sections, one per pair with a conservative force
    bond.table      ``bond_style table`` sections, one per tabulated bond type (if any)
    export.json     what was exported: units, conversion factors, friction fits, table grids

and the run writes ``thermo.dat`` (step, temperature, pressure, potential energy every
``thermo_interval`` steps), ``rdf.dat`` and ``msd.dat`` (LAMMPS ``compute rdf`` / ``compute
msd``, averaged over the run) and ``traj.lammpstrj`` (unwrapped positions and velocities every
``sample_interval`` steps), which :func:`read_lammps_thermo` and :func:`read_lammps_dump` read
back in mzdpd units so the same estimators measure both engines.

Units
-----
mzdpd works in nm, ps, amu, kJ/mol (docs/design.md §1); LAMMPS has no such unit set, so every number
is converted explicitly by a :class:`LammpsUnits` (factor = LAMMPS units per mzdpd unit):

* ``"lj"`` (default): LAMMPS reduced units with σ = 1 nm, ε = 1 kJ/mol, m = 1 amu, hence
  τ = σ √(m/ε) = 1 ps and k_B = 1. Lengths, times, masses, energies, forces, frictions and
  pressures keep their mzdpd values (factor 1); the temperature is T* = k_BT / ε, i.e. kT in
  kJ/mol. This is the cleanest choice: nothing but the temperature changes.
* ``"real"``: Å, fs, g/mol, kcal/mol, K, atm. Length × 10, time × 1000, energy / 4.184,
  force / 41.84, velocity × 0.01, friction × 2.39006 (kcal mol⁻¹ fs Å⁻²), pressure × 16.388
  (atm, with LAMMPS's own kcal mol⁻¹ Å⁻³ → atm factor 68568.415), temperature
  T = (kT / 4.184) / 0.0019872067 K (LAMMPS's own k_B, so that LAMMPS's k_BT equals the model's
  kT exactly).

Pair forces
-----------
``pair_style table linear N`` interpolates f and U linearly in r² between N points; a table
section is written with ``N n RSQ r_in r_c``, n = N points uniform in r² from the inner cutoff
r_in to the pair cutoff r_c, so that LAMMPS uses the written values without splining them
(``match``). At every grid point the force is the built-in engine's own tabulated force
(:meth:`CGModel.tabulate`, linear in r between its points) and the energy is its exact integral
U(r) = ∫_r^{r_c} f(s) ds, so U(r_c) = 0 and U = ∫f to rounding, except where the sampled force
has a local extremum: there the exact integral fails LAMMPS's check of f against the secant
slopes of U ("N of M force values in table ... are inconsistent with -dE/dr"; 278 of 5001 for
star_melt_small's model), and U takes the secant slopes closest to ∫f that pass it
(:func:`~mzdpd.export.lammps.tables.check_consistent_energy`; U moves by ~1e-6 k_BT for that
model, reported as ``table_energy_max_adjustment``). One exception for the force: LAMMPS
interpolates f/r (not f) linearly in r², and on the first interval [r_in, r_1] of a soft core
f/r ∝ 1/r changes by r_1/r_in ≈ 100×, so the chord would overshoot the force up to ~50 f(0); the
first point is written as f(r_1) r_in/r_1, which makes f = f(r_1) r/r_1 there (bounded, no
spike; r_1 = r_c/√(N − 1)). The remaining difference is the interpolation (f/r linear in r²
against f linear in r), reported per pair at the r² midpoints of the intervals as
``table_interpolation_error`` = ∫|f_LAMMPS − f_mzdpd| r² dr / ∫|f_mzdpd| r² dr (weighted like
the pairs of a uniform fluid, as the virial and the forces feel it) and
``table_interpolation_max_error`` = max |f_LAMMPS − f_mzdpd| / max |f|. Near r → 0 of a soft
core f/r ∝ 1/r makes the chord a few % off in the first intervals whatever N (the error of the
k-th interval is scale free, ~1/(32 k²) of f(0)), so the maximum stays at a few % while the
region it affects, r ≲ 3 r_1, shrinks as N^(-1/2).

Inner cutoff r_in: LAMMPS stops ("Pair distance < table inner cutoff") if a pair comes closer.
It is the largest r below which β U(r) ≥ ``inner_barrier`` (default 40: a Boltzmann factor
e⁻⁴⁰ ≈ 4·10⁻¹⁸, never sampled), and at least ``inner_fraction`` · r_c (default 10⁻⁴) for soft
potentials (Groot–Warren) whose U(0) is finite and that do reach r → 0.

Friction
--------
mzdpd's pair friction (docs/design.md §6) is F^D = −γ∥(r)(e·v)e − γ⊥(r)(1 − ee)·v with random force
variance 2k_BTγ/Δt. LAMMPS ``pair_style dpd/ext/tstat`` (DPD-BASIC package) computes, with
w = 1 − r/r_c and per-pair ``gamma``, ``gamma_perp``, ``s``, ``s_perp``:

    F^D = −γ w^{2s} (e·v) e − γ⊥ w^{2s⊥} (1 − ee)·v
    F^R = σ w^s ξ e + σ⊥ w^{s⊥} (1 − ee)·ξ⃗,  σ² = 2k_BTγ, σ⊥² = 2k_BTγ⊥, ξ ~ N(0, 1)/√Δt

(the weight exponent s enters the friction as w^{2s}, the noise as w^s), so it is exactly
mzdpd's equations for the weight form γ(r) = γ₀ (1 − r/r_c)^x with γ = γ₀ and **s = x/2**.
``pair_style dpd/tstat`` is the case γ⊥ = 0, x = 2 (F^D = −γ w² (e·v) e). A model friction in
the weight form (the Green–Kubo weight fit, a given γ) is written with its own γ₀ and x; LAMMPS
cannot take a tabulated γ(r), so a tabulated γ∥(r) or γ⊥(r) (a spline fit, a user table) is
fitted to the weight form on the engine's grid and that pair's cutoff
(:func:`mzdpd.model.friction_fit.fit_model_friction`, the one place a friction becomes a weight
form); the parameters go into the script and the fit errors (zero for a weight form) into the
result and ``export.json``.
``dpd/tstat`` is written when no pair has γ⊥ and every fitted exponent is 2 (to 10⁻⁶),
``dpd/ext/tstat`` otherwise; ``comm_modify vel yes`` gives the ghost atoms their velocities.

Integrator: ``fix nve`` (velocity Verlet; the pair friction sees the half-step velocities), which
is mzdpd's ``vv`` integrator with λ = ½. Bonded pairs keep their pair forces
(``special_bonds lj/coul 1 1 1``), as in the built-in engine.

Bonds
-----
``harmonic`` U = ½ k (r − r0)² → LAMMPS ``harmonic`` K = k/2 (LAMMPS has no ½);
``fene`` U = −½ k R0² ln(1 − (r/R0)²) → LAMMPS ``fene`` K = k, R0, ε = 0, σ = 0 (no WCA part);
``table`` → ``bond_style table linear N`` on the engine's own grid of N points from 0 to the
table's end (:meth:`CGModel.tabulate_bonds`), beyond which both engines stop (a broken bond).
Mixed kinds give ``bond_style hybrid``.
"""

from mzdpd.export.errors import ExportError
from mzdpd.export.lammps.export import export_lammps
from mzdpd.export.lammps.output import (
    LammpsDump,
    LammpsRDF,
    LammpsThermo,
    read_lammps_dump,
    read_lammps_rdf,
    read_lammps_thermo,
)
from mzdpd.export.lammps.result import LammpsExport, PairExport
from mzdpd.export.lammps.runner import LammpsRun, lammps_executable, open_lammps_library, run_lammps
from mzdpd.export.lammps.units import LAMMPS_UNITS, LammpsUnits

__all__ = [
    "LAMMPS_UNITS",
    "ExportError",
    "LammpsDump",
    "LammpsExport",
    "LammpsRDF",
    "LammpsRun",
    "LammpsThermo",
    "LammpsUnits",
    "PairExport",
    "export_lammps",
    "lammps_executable",
    "open_lammps_library",
    "read_lammps_dump",
    "read_lammps_rdf",
    "read_lammps_thermo",
    "run_lammps",
]

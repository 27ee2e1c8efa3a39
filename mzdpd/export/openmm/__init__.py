"""Export a :class:`~mzdpd.model.cgmodel.CGModel` to OpenMM (issue #7, docs/design.md §2, §6).

:func:`export_openmm` writes, next to each other (``FILE.xml`` is the path given)::

    FILE.xml             the serialized System (openmm.XmlSerializer): masses, box,
                         conservative pair forces, bonds
    FILE.integrator.xml  the serialized openmm.DPDIntegrator: temperature, Δt, seed,
                         particle types, friction and cutoff of every type pair
    FILE.virial.xml      a second System whose potential "energy" is the virial
                         W = Σ_pairs r f(r) + Σ_bonds r f_b(r) (kJ/mol), for the pressure
    FILE.state.xml       the initial openmm.State: positions, velocities (nm, nm/ps), box
    FILE.json            metadata: bead types, masses, pairs, kT, friction fits, provenance
    run_openmm.py        a script that loads these, runs them with DPDIntegrator and writes
                         thermo (kT, pressure), RDF and MSD to an npz (needs only openmm, numpy)

Conservative pair forces
------------------------
The built-in engine takes per pair a linear force table f_k on r_k = k Δ (Δ = r_c/(n − 1)) and the
energy U(r) = ∫_r^{r_c} f(s) ds, exact for the linear force (:meth:`CGModel.tabulate`). The
export is one ``CustomNonbondedForce`` (periodic cutoff = the largest pair cutoff, no switch, no
long-range correction, no exclusions: the engine has none either) with the energy

    E = Σ_{i<j} [1 − step(r − r_c(t_i, t_j))] · U(r, p(t_i, t_j))

where ``t`` is the per-particle parameter ``type`` (the bead type index), ``p(a, b)`` a
``Discrete2DFunction`` giving the pair row and ``r_c(a, b)`` one giving the pair's own cutoff,
so every pair keeps its cutoff however asymmetric. ``U(r, p)`` is a ``Continuous2DFunction``
over (r, p) whose row p holds U_p on a uniform grid x_j = −m h + j h, h = r_max/(table_points − 1),
reaching m = 20 nodes beyond 0 and the largest cutoff, with U continued past [0, r_c] by the
engine's first and last force segment (linear f, quadratic U). On an integer p the bicubic
surface is exactly the natural cubic spline of row p, and OpenMM differentiates that spline, so
the force is −dU/dr of a C² interpolant of the engine's energy: the padding keeps the natural
end conditions 20 nodes away (their error decays by 2 − √3 per node), and the step cuts the
force to zero at r_c exactly, as the engine does. A model with one pair uses a
``Continuous1DFunction`` U(r). :attr:`OpenMMExport.force_table_error` is the largest
|−dU_spline/dr − f_engine| over a fine grid in [0, r_c) of each pair (kJ mol⁻¹ nm⁻¹), from the
same natural spline (scipy), so the export checks itself.

Bonds
-----
``CustomBondForce`` terms with periodic minimum images (as the engine's bonds):
harmonic U = ½ k (r − r0)², FENE U = −½ k R0² ln(1 − (r/R0)²), and for a tabulated bond type a
two-particle ``CustomCompoundBondForce`` (CustomBondForce takes no tables) with a
``Continuous1DFunction`` of the engine's energy table on [0, r_max] (padded as above; the engine
stops at r ≥ r_max, OpenMM's table continues the last segment for 20 nodes and is zero beyond).

Friction (openmm.DPDIntegrator)
-------------------------------
OpenMM's DPD (theory guide; ReferenceDPDDynamics / common dpd.cc) updates, for each pair within
its type-pair cutoff r_c after a half drift, the relative velocity along e exactly:

    (e·v_ij)' = α (e·v_ij) + sqrt(k_BT/μ (1 − α²)) ξ,   α = exp(−2 f ω(r)² Δt),  ω = 1 − r/r_c

with μ = m_i m_j/(m_i + m_j) and f the type pair's "friction" (ps⁻¹). The engine's exact pair
update (``shardlow``) decays the same relative velocity by exp(−γ∥(r) Δt/μ), so OpenMM is the
radial friction γ∥(r) = 2 μ f (1 − r/r_c)² (amu/ps), a fixed weight exponent s = 2 and no
transverse friction. The model's γ∥(r) in the weight form γ₀ (1 − r/r_c)² is exported as it
is, as f = γ₀/(2μ); any other γ∥(r) (another exponent, a table) is fitted to that form on the
engine's grid by :func:`mzdpd.model.friction_fit.fit_model_friction` (``exponent_parallel=2``);
the fit errors (RMS, amu/ps, and relative L1; zero without a fit) are returned per pair.

γ⊥(r) **cannot be exported**: DPDIntegrator has no transverse friction. A model with a nonzero
γ⊥ is exported without it, with an :class:`OpenMMExportWarning` naming the pairs and their γ⊥
(weight-form fit, for the size), and :attr:`OpenMMExport.unexported_perpendicular` lists them; it
changes the dynamics (less friction: larger diffusion, lower viscosity) but not the structure or
the pressure. ``strict=True`` makes it an error instead.

Initial state
-------------
``state`` (an engine :class:`~mzdpd.dpd.State`, with bonds if the model has bond types, or the
path of a CG H5MD file whose last frame is taken, species by name and bonds from its
``connectivity/<bond type>`` datasets: :func:`mzdpd.dpd.initial_state.state_from_h5md`),
or an ideal-gas start :meth:`State.random` of ``n_beads`` beads at ``density`` (nm⁻³) or in
``box`` (nm) with velocities at ``kT``; a random start is energy-minimised by the script before
the run (``minimize`` in the metadata) because tabulated cores can overlap.

Units are OpenMM's, as mzdpd's (docs/design.md §1): nm, ps, amu, kJ/mol, K = kT/k_B.
"""

from mzdpd.export.errors import OpenMMExportError, OpenMMExportWarning
from mzdpd.export.openmm.export import OpenMMExport, export_openmm
from mzdpd.export.openmm.integrator import (
    OPENMM_FRICTION_EXPONENT,
    PairFrictionExport,
    UnexportedFriction,
)

__all__ = [
    "OPENMM_FRICTION_EXPONENT",
    "OpenMMExport",
    "OpenMMExportError",
    "OpenMMExportWarning",
    "PairFrictionExport",
    "UnexportedFriction",
    "export_openmm",
]

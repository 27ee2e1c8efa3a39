"""Atom-to-bead mapping (docs/design.md §4): schemes, the per-frame mapper and offline mapping.

* :class:`MappingScheme`: which atoms make up each bead (per molecule, explicit groups, star
  arms), saved and loaded as JSON.
* :class:`Mapper` → :class:`CGFrame`: bead centres, velocities, forces and bead-pair forces of
  one frame (numba kernels of :mod:`mzdpd.kernels.mapping`), for the OpenMM reporter and
  :func:`map_trajectory`.
* :class:`NonbondedParameters`, :func:`nonbonded_from_openmm`, :func:`load_system_xml`: the
  Lennard-Jones parameters the pair forces need.
* :func:`map_trajectory` → :class:`MapResult`: any MDAnalysis trajectory to a CG H5MD file, in
  the units of :class:`TrajectoryUnits` (lj, real, metal, nm); :func:`inspect_trajectory`
  checks one without mapping it.
* :class:`PairPotential`, :func:`nonbonded_from_pair_potential`: pair forces from a table of
  LJ/WCA coefficients per atom-type pair, for runs without an OpenMM System.

``map_trajectory`` imports MDAnalysis and the System functions import OpenMM only when called.
"""

from mzdpd.mapping.mapper import CGFrame, Mapper
from mzdpd.mapping.nonbonded import NonbondedParameters, load_system_xml, nonbonded_from_openmm
from mzdpd.mapping.offline import MapResult, TrajectoryInfo, inspect_trajectory, map_trajectory
from mzdpd.mapping.pair_potential import PairPotential, nonbonded_from_pair_potential
from mzdpd.mapping.scheme import (
    SCHEME_NAMES,
    MappingError,
    MappingScheme,
    MappingWarning,
    arms_from_bonds,
    molecules_from_bonds,
)
from mzdpd.mapping.trajectory_units import UNIT_STYLES, TrajectoryUnits, trajectory_units

__all__ = [
    "SCHEME_NAMES",
    "UNIT_STYLES",
    "CGFrame",
    "MapResult",
    "Mapper",
    "MappingError",
    "MappingScheme",
    "MappingWarning",
    "NonbondedParameters",
    "PairPotential",
    "TrajectoryInfo",
    "TrajectoryUnits",
    "arms_from_bonds",
    "inspect_trajectory",
    "load_system_xml",
    "map_trajectory",
    "molecules_from_bonds",
    "nonbonded_from_openmm",
    "nonbonded_from_pair_potential",
    "trajectory_units",
]

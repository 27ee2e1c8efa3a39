"""Atom-to-bead mapping (docs/design.md §4): schemes, the per-frame mapper and offline mapping.

* :class:`MappingScheme`: which atoms make up each bead (per molecule, explicit groups, star
  arms), saved and loaded as JSON.
* :class:`Mapper` → :class:`CGFrame`: bead centres, velocities, forces and bead-pair forces of
  one frame (numba kernels of :mod:`mzdpd.kernels.mapping`), for the OpenMM reporter and
  :func:`map_trajectory`.
* :class:`NonbondedParameters`, :func:`nonbonded_from_openmm`, :func:`load_system_xml`: the
  Lennard-Jones parameters the pair forces need.
* :func:`map_trajectory` → :class:`MapResult`: any MDAnalysis trajectory to a CG H5MD file.

``map_trajectory`` imports MDAnalysis and the System functions import OpenMM only when called.
"""

from mzdpd.mapping.mapper import CGFrame, Mapper
from mzdpd.mapping.nonbonded import NonbondedParameters, load_system_xml, nonbonded_from_openmm
from mzdpd.mapping.offline import MapResult, map_trajectory
from mzdpd.mapping.scheme import (
    SCHEME_NAMES,
    MappingError,
    MappingScheme,
    MappingWarning,
    arms_from_bonds,
    molecules_from_bonds,
)

__all__ = [
    "SCHEME_NAMES",
    "CGFrame",
    "MapResult",
    "Mapper",
    "MappingError",
    "MappingScheme",
    "MappingWarning",
    "NonbondedParameters",
    "arms_from_bonds",
    "load_system_xml",
    "map_trajectory",
    "molecules_from_bonds",
    "nonbonded_from_openmm",
]

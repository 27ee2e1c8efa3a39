"""Exporters of a CG model to other engines: :mod:`mzdpd.export.lammps` (an input deck LAMMPS
runs as it stands, and readers of what it writes) and :mod:`mzdpd.export.openmm` (a System, a
DPDIntegrator, a State and a run script). Each is a short composition of small writers."""

"""Radial distribution functions per bead-type pair from a CG H5MD file (docs/design.md §5).

:func:`rdf_from_h5md` streams the frames of a CG trajectory (written by the offline mapper or the
on-the-fly reporter) through :class:`mzdpd.analysis.RadialDistribution`::

    rdf = rdf_from_h5md("cg.h5md", r_max=2.5, n_bins=125)
    r, g, g_error = rdf.pair("STAR", "STAR")

For type pair (a, b), with ``h_ab(k)`` the pairs counted in shell k, ``P_ab`` the number of
(intermolecular) a–b pairs, ``V`` the frame's box volume and ``V_k = 4π/3 (r_{k+1}³ − r_k³)``::

    g_ab(r_k) = ⟨ h_ab(k) / (P_ab V_k / V) ⟩_frames

with standard errors from ``n_blocks`` contiguous blocks of frames,
``σ_g = std(block means, ddof = 1) / √n_blocks``. Units: r in nm, g dimensionless.

This module also holds :class:`EstimatorError` and :class:`EstimatorWarning`, shared by every
estimator of :mod:`mzdpd.estimators`.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from mzdpd.analysis import RadialDistribution, RDFResult
from mzdpd.errors import EstimatorError, MzdpdWarning
from mzdpd.io.h5md import CGFrames, open_cg_frames

__all__ = [
    "EstimatorError",
    "EstimatorWarning",
    "RDFEstimate",
    "rdf_from_h5md",
]


class EstimatorWarning(MzdpdWarning):
    """An estimate is usable but suspect (cutoff where g ≠ 1, extrapolated core, ...)."""


def _warn(messages: list[str], message: str) -> None:
    """Record ``message`` and issue it as an :class:`EstimatorWarning`."""
    messages.append(message)
    warnings.warn(message, EstimatorWarning, stacklevel=3)


def _open_cg(path: str | os.PathLike[str], group: str | None, frames: Any) -> CGFrames:
    """The CG file ``path`` to stream (:func:`mzdpd.io.h5md.open_cg_frames`), its problems as
    :class:`EstimatorError`."""
    return open_cg_frames(path, group, frames, error=EstimatorError)


# ---------------------------------------------------------------------------------------------
# RDF
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RDFEstimate(RDFResult):
    """An :class:`~mzdpd.analysis.RDFResult` (``r``, ``edges`` nm; ``g``, ``g_error``
    (n_types, n_types, n_bins); ``coordination``; ``n_frames``; ``n_blocks``) that also knows
    where it came from.

    Attributes (beyond those of ``RDFResult``)
    ----------
    type_names : bead-type names, index = type index of ``g``.
    source : the H5MD file read.
    molecule_source : where the same-molecule exclusion came from: ``"file"``
        (``mapping/molecule_of_bead``), ``"argument"`` or ``"none"`` (all pairs counted).
    warnings : messages also issued as :class:`EstimatorWarning`.
    """

    type_names: tuple[str, ...]
    source: str
    molecule_source: str
    warnings: tuple[str, ...]

    def type_index(self, t: str | int) -> int:
        """Index of bead type ``t`` (a name or an index)."""
        if isinstance(t, str):
            if t not in self.type_names:
                raise EstimatorError(f"bead type {t!r} is not in the RDF types {self.type_names}")
            return self.type_names.index(t)
        if not 0 <= int(t) < len(self.type_names):
            raise EstimatorError(f"bead type index {t} out of range for {self.type_names}")
        return int(t)

    def pair(self, a: str | int, b: str | int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(r, g_ab(r), σ_g)`` of bead types ``a`` and ``b`` (names or indices)."""
        i, j = self.type_index(a), self.type_index(b)
        return self.r, self.g[i, j], self.g_error[i, j]


def rdf_from_h5md(
    path: str | os.PathLike[str],
    r_max: float,
    n_bins: int,
    *,
    frames: Any = None,
    n_blocks: int = 5,
    exclude_same_molecule: bool = True,
    molecule: np.ndarray | None = None,
    group: str | None = None,
) -> RDFEstimate:
    """g_ab(r) for every bead-type pair of a CG H5MD file, with block-average errors.

    Parameters
    ----------
    path : CG H5MD file (positions in nm, ``species`` with ``names`` for the bead types; a file
        without ``species`` has one type ``"0"``).
    r_max : histogram range ``[0, r_max)``, nm; must lie below half the smallest box edge of
        every selected frame (the minimum image must be unique).
    n_bins : number of bins, Δr = r_max / n_bins.
    frames : frame selection like a NumPy index (int, slice, array of ints); ``None``: all.
    n_blocks : contiguous blocks of frames behind ``g_error`` (2 … 32); with fewer frames than
        blocks ``g_error`` is zero and a warning says so.
    exclude_same_molecule : leave out bead pairs of one molecule (their distance is set by the
        bonds, not by the pair potential), with molecule ids from ``molecule`` if given, else
        from the file's ``mapping/molecule_of_bead`` if present, else no exclusion.
    molecule : (N,) int molecule id of each bead, overriding the file's.
    group : particle group; ``None``: the only group, or ``trajectory``.
    """
    cg = _open_cg(path, group, frames)
    r_max = float(r_max)
    half = 0.5 * float(cg.box.min())
    if not r_max < half:
        raise EstimatorError(
            f"{cg.path}: r_max = {r_max:g} nm is not below half the smallest box edge "
            f"({half:g} nm); choose r_max < {half:g} nm"
        )
    messages: list[str] = []
    mol = None
    molecule_source = "none"
    if exclude_same_molecule:
        if molecule is not None:
            mol = np.asarray(molecule)
            if mol.shape != (cg.n_beads,) or not np.issubdtype(mol.dtype, np.integer):
                raise EstimatorError(
                    f"molecule must be ({cg.n_beads},) integer ids, one per bead of {cg.path}; "
                    f"got shape {mol.shape} and dtype {mol.dtype}"
                )
            molecule_source = "argument"
        elif cg.molecule is not None:
            mol = cg.molecule
            molecule_source = "file"
        if mol is not None and np.unique(mol).size == mol.size:
            mol = None  # one bead per molecule: nothing to exclude, skip the test in the kernel
    rdf = RadialDistribution(len(cg.type_names), r_max, int(n_bins), molecule=mol)
    for position, box, _ in cg.iter_frames():
        rdf.accumulate(position, box, cg.types)
    res = rdf.result(n_blocks)
    if res.n_blocks == 0:
        _warn(
            messages,
            f"{cg.path}: {res.n_frames} frames for {n_blocks} blocks: g_error is zero (no "
            "error estimate); use more frames or fewer blocks",
        )
    return RDFEstimate(
        r=res.r,
        edges=res.edges,
        g=res.g,
        g_error=res.g_error,
        coordination=res.coordination,
        n_frames=res.n_frames,
        n_blocks=res.n_blocks,
        type_names=cg.type_names,
        source=str(cg.path),
        molecule_source=molecule_source,
        warnings=tuple(messages),
    )

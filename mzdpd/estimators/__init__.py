"""Estimators of the CG model from mapped data (docs/design.md §5).

* :mod:`mzdpd.estimators.rdf` — RDF per bead-type pair from a CG H5MD file
  (:func:`rdf_from_h5md`), and the estimators' :class:`EstimatorError` / :class:`EstimatorWarning`;
* :mod:`mzdpd.estimators.boltzmann` — Boltzmann inversion U = −k_BT ln g with a repulsive core
  (:func:`boltzmann_inversion`, :class:`PotentialTable`, :func:`to_pair_interaction`);
* :mod:`mzdpd.estimators.force_matching` — MS-CG force matching with B-splines
  (:class:`ForceMatching`, :func:`force_matching_from_h5md`);
* :mod:`mzdpd.estimators.friction` — Green–Kubo friction (:class:`GreenKuboFriction`,
  :func:`friction_from_h5md`, :func:`fit_friction`) and the time-scale diagnostic
  (:func:`timescale_separation`);
* :mod:`mzdpd.estimators.ibi` — iterative Boltzmann inversion, one or several bead types
  (:class:`IterativeBoltzmannInversion`);
* :mod:`mzdpd.estimators.memory_kernel` — pair memory kernels K∥(r, t), K⊥(r, t) and their
  positive multi-exponential fit (:class:`PairMemoryKernel`);
* :mod:`mzdpd.estimators.assemble` — the CG model from a potential route and a friction
  (:func:`assemble_model`).
"""

from mzdpd.estimators.boltzmann import (
    PotentialTable,
    boltzmann_inversion,
    repulsive_core,
    to_pair_interaction,
)
from mzdpd.estimators.force_matching import (
    FMPairResult,
    ForceMatching,
    ForceMatchingResult,
    force_matching_from_h5md,
)
from mzdpd.estimators.rdf import EstimatorError, EstimatorWarning, RDFEstimate, rdf_from_h5md

__all__ = [
    "EstimatorError",
    "EstimatorWarning",
    "FMPairResult",
    "ForceMatching",
    "ForceMatchingResult",
    "PotentialTable",
    "RDFEstimate",
    "boltzmann_inversion",
    "force_matching_from_h5md",
    "rdf_from_h5md",
    "repulsive_core",
    "to_pair_interaction",
]

# ---- Green–Kubo friction --------------------------------------------------------------------
from mzdpd.estimators.friction import (
    FrictionFit,
    FrictionResult,
    GreenKuboFriction,
    GreenKuboWarning,
    TimescaleResult,
    fit_friction,
    friction_from_h5md,
    timescale_separation,
)

__all__ += [
    "FrictionFit",
    "FrictionResult",
    "GreenKuboFriction",
    "GreenKuboWarning",
    "TimescaleResult",
    "fit_friction",
    "friction_from_h5md",
    "timescale_separation",
]

# ---- iterative Boltzmann inversion -----------------------------------------------------------
from mzdpd.estimators.ibi import (  # noqa: E402
    IBIIteration,
    IBIPairRecord,
    IBIResult,
    IterativeBoltzmannInversion,
)

__all__ += ["IBIIteration", "IBIPairRecord", "IBIResult", "IterativeBoltzmannInversion"]

# ---- the CG model from the estimates ---------------------------------------------------------
from mzdpd.estimators.assemble import (  # noqa: E402
    FRICTION_VARIANTS,
    PairFriction,
    assemble_model,
    file_sha256,
)

__all__ += ["FRICTION_VARIANTS", "PairFriction", "assemble_model", "file_sha256"]

# ---- pair memory kernels (non-Markovian friction) ---------------------------------------------
from mzdpd.estimators.memory_kernel import (  # noqa: E402
    MemoryKernelFit,
    MemoryKernelWarning,
    PairMemoryKernel,
    PairMemoryKernelResult,
    fit_memory_kernel,
    read_memory_kernel,
    write_memory_kernel,
)

__all__ += [
    "MemoryKernelFit",
    "MemoryKernelWarning",
    "PairMemoryKernel",
    "PairMemoryKernelResult",
    "fit_memory_kernel",
    "read_memory_kernel",
    "write_memory_kernel",
]

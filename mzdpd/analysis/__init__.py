"""Analysis: quantities measured on trajectories, CG and mapped MD alike (docs/design.md §6, §7).

* :mod:`mzdpd.analysis.statistics` — block averages and block errors of correlated series
  (:func:`block_average`, :func:`blocking_average`, :func:`block_error`,
  :class:`ContiguousBlocks`);
* :mod:`mzdpd.analysis.rdf` — radial distribution functions by type pair
  (:class:`RadialDistribution` → :class:`RDFResult`);
* :mod:`mzdpd.analysis.correlation` — MSD and VACF, streamed on a multiple-tau correlator
  (:class:`MeanSquaredDisplacement`, :class:`VelocityAutocorrelation`,
  :func:`multiple_tau_lags`) or from a stored trajectory by FFT
  (:func:`msd_vacf_from_trajectory`, :func:`unwrap_positions`), and
  :func:`summed_autocorrelation`;
* :mod:`mzdpd.analysis.diffusion` — diffusion coefficients from the MSD (Einstein) and the VACF
  (Green–Kubo), with errors from particle subsets and from time blocks;
* :mod:`mzdpd.analysis.compressibility` — the static structure factor S(q) on a box's
  wavevectors and the isothermal compressibility κ_T = S(q → 0)/(ρ k_BT) of a one-component
  fluid (:class:`StructureFactor`, :func:`isothermal_compressibility`);
* :mod:`mzdpd.analysis.samplers` — engine samplers feeding the live state to the accumulators
  (:class:`RDFSampler`, :class:`CorrelationSampler`).

Arrays in, frozen results out; no configuration and no file I/O. The numba kernels behind them
live in :mod:`mzdpd.kernels`. The comparison of CG against MD (error metrics) is
:mod:`mzdpd.validation`.
"""

from mzdpd.analysis.compressibility import (
    CompressibilityResult,
    StructureFactor,
    StructureFactorResult,
    box_wavevectors,
    isothermal_compressibility,
)
from mzdpd.analysis.correlation import (
    MeanSquaredDisplacement,
    MSDResult,
    VACFResult,
    VelocityAutocorrelation,
    msd_vacf_from_trajectory,
    multiple_tau_lags,
    summed_autocorrelation,
    unwrap_positions,
)
from mzdpd.analysis.diffusion import (
    DiffusionBlocks,
    DiffusionResult,
    diffusion_coefficient,
    diffusion_from_msd,
    diffusion_msd_time_blocks,
    diffusion_time_blocks,
    diffusion_with_time_blocks,
    einstein_fit_mask,
    green_kubo_diffusion,
    with_time_block_error,
)
from mzdpd.analysis.rdf import RadialDistribution, RDFResult
from mzdpd.analysis.samplers import CorrelationSampler, RDFSampler
from mzdpd.analysis.statistics import (
    BlockingResult,
    ContiguousBlocks,
    block_average,
    block_error,
    blocking_average,
    student_t_factor,
)

__all__ = [
    "BlockingResult",
    "CompressibilityResult",
    "ContiguousBlocks",
    "CorrelationSampler",
    "DiffusionBlocks",
    "DiffusionResult",
    "MSDResult",
    "MeanSquaredDisplacement",
    "RDFResult",
    "RDFSampler",
    "RadialDistribution",
    "StructureFactor",
    "StructureFactorResult",
    "VACFResult",
    "VelocityAutocorrelation",
    "block_average",
    "block_error",
    "blocking_average",
    "box_wavevectors",
    "diffusion_coefficient",
    "diffusion_from_msd",
    "diffusion_msd_time_blocks",
    "diffusion_time_blocks",
    "diffusion_with_time_blocks",
    "einstein_fit_mask",
    "green_kubo_diffusion",
    "isothermal_compressibility",
    "msd_vacf_from_trajectory",
    "multiple_tau_lags",
    "student_t_factor",
    "summed_autocorrelation",
    "unwrap_positions",
    "with_time_block_error",
]

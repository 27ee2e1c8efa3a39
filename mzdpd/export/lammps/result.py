"""What an export wrote: :class:`LammpsExport` (paths, units, styles, friction fits) and one
:class:`PairExport` per model pair."""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from mzdpd.export.lammps.runner import lammps_command
from mzdpd.export.lammps.units import LammpsUnits
from mzdpd.model.friction_fit import PairFrictionFit

__all__ = ["LammpsExport", "PairExport"]


@dataclass(frozen=True)
class PairExport:
    """How one model pair was written: LAMMPS types (1-based), cutoff and table grid in LAMMPS
    units, and the friction coefficients in LAMMPS units."""

    pair: str
    lammps_types: tuple[int, int]
    cutoff: float  # LAMMPS length
    table_keyword: str | None
    table_inner_cutoff: float | None  # LAMMPS length
    table_interpolation_error: float | None  # ∫|f_L − f| r² dr / ∫|f| r² dr (interval midpoints)
    table_interpolation_max_error: float | None  # max |f_L − f| / max |f| (near r_in)
    gamma: float  # LAMMPS friction units
    gamma_perp: float
    s: float  # LAMMPS weight exponent, = mzdpd exponent / 2
    s_perp: float
    #: points where U = ∫f alone would fail LAMMPS's −dE/dr check (the force's local extrema),
    #: and the largest change of U that passing it took (LAMMPS energy units)
    table_energy_adjusted_points: int | None = None
    table_energy_max_adjustment: float | None = None


@dataclass(frozen=True)
class LammpsExport:
    """What :func:`export_lammps` wrote (paths) and how (units, styles, friction fits)."""

    directory: Path
    input_script: Path
    data_file: Path
    pair_table_file: Path | None
    bond_table_file: Path | None
    summary_file: Path
    thermo_file: Path  # written by the LAMMPS run
    rdf_file: Path
    msd_file: Path
    dump_file: Path
    units: LammpsUnits
    pair_style: str
    friction_style: str | None  # "dpd/tstat", "dpd/ext/tstat" or None
    friction_fits: tuple[PairFrictionFit, ...]
    pairs: tuple[PairExport, ...]
    n_atoms: int
    n_bonds: int
    box: tuple[float, float, float]  # nm
    kT: float  # kJ/mol
    dt: float  # ps
    steps: int
    thermo_interval: int
    sample_interval: int
    seed: int  # the LAMMPS seed in [1, 9e8]
    state_source: str
    #: what the export changed (a memory model written as its Markovian limit)
    notes: tuple[str, ...] = ()

    def fit_errors(self) -> dict[str, dict[str, dict[str, float]]]:
        """Per pair, per friction (parallel, perpendicular): γ₀ (amu/ps), exponent, RMS error
        (amu/ps) and relative L1 error of the weight-form fit."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for f in self.friction_fits:
            row = {}
            for name, fit in (("parallel", f.parallel), ("perpendicular", f.perpendicular)):
                if fit is not None:
                    row[name] = asdict(fit)
            if row:
                out[f.pair] = row
        return out

    def command(self, n_ranks: int = 1) -> list[str]:
        """The command line that runs this export (from its directory)."""
        return lammps_command(self.input_script.name, n_ranks)

    def shell_command(self, n_ranks: int = 1) -> str:
        """:meth:`command` as one shell line, run from anywhere: the wheel's binary needs the
        ``mpich`` wheel's ``libmpi`` on ``LD_LIBRARY_PATH``."""
        import shlex

        lib = Path(sys.prefix) / "lib"
        cmd = " ".join(shlex.quote(c) for c in self.command(n_ranks))
        return f"cd {shlex.quote(str(self.directory))} && LD_LIBRARY_PATH={lib} {cmd}"

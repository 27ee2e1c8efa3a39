"""mzdpd: bottom-up Mori–Zwanzig dissipative particle dynamics.

Units are OpenMM's everywhere: nm, ps, amu, kJ/mol, K (see ``mzdpd.units``).
"""

import os
from importlib.metadata import PackageNotFoundError, version

# numba's OpenMP threads wait passively (sleep) at the end of a parallel region unless the user
# chose otherwise. libgomp's default spins for a while first; on a machine shared with other
# processes, the spinning thread burns the share of CPU its partner needs to finish, and every
# one of the engine's parallel regions per step ends at such a barrier: on the Groot–Warren
# fluid (N = 24000, 2 threads, machine load 7–8) vv ran at 7–10 steps/s spinning and 31–38
# passive (benchmarks/gw_vs_lammps.py, CHANGELOG). Set before numba loads its OpenMP layer
# (at the first parallel kernel call); OMP_WAIT_POLICY=active restores the spinning.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

try:
    __version__ = version("mzdpd")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"

__all__ = ["__version__"]

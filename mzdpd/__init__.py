"""mzdpd: bottom-up Mori–Zwanzig dissipative particle dynamics.

Units are OpenMM's everywhere: nm, ps, amu, kJ/mol, K (see ``mzdpd.units``).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("mzdpd")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.1.0"

__all__ = ["__version__"]

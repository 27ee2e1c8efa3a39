"""The one exception raised by :mod:`mzdpd.config` (defined in :mod:`mzdpd.errors`).

Every message is ONE line that names the scene file and the offending key::

    configs/x.toml: dpd.dt = -0.01: must be > 0 (time step in ps) or "auto"
    configs/x.toml: dpd.dtt: unknown key; allowed keys here: integrator, dt, ...
    configs/x.toml: model.pairs."A-A".a: missing; required: a number >= 0 (...)
"""

from mzdpd.errors import ConfigError, one_line

__all__ = ["ConfigError", "one_line"]

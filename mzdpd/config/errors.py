"""The one exception raised by :mod:`mzdpd.config`.

Every message is ONE line that names the scene file and the offending key::

    configs/x.toml: dpd.dt = -0.01: must be > 0 (time step in ps)
    configs/x.toml: dpd.dtt: unknown key; allowed keys here: integrator, dt, ...
    configs/x.toml: model.pairs."A-A".a: missing; required: a number >= 0 (...)
"""

from __future__ import annotations

import unicodedata

__all__ = ["ConfigError", "one_line"]

_LINE_BREAKS = frozenset("\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")


def one_line(text: str) -> str:
    """``text`` with line breaks, control characters and lone surrogates escaped.

    The result never splits into more than one line (``str.splitlines``) and can always be
    encoded as UTF-8, so it is safe to print on a terminal or write to a log.
    """
    out = []
    for ch in text:
        if ch in _LINE_BREAKS or unicodedata.category(ch) in ("Cc", "Cs", "Zl", "Zp"):
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)


class ConfigError(Exception):
    """A scene file is missing, unreadable, not valid TOML or does not match the schema.

    ``str(error)`` is the first problem found, on one line:
    ``<file>: <key.path> = <value>: <what is allowed>``. ``error.errors`` lists every problem
    found (each in the same one-line form). ``error.exit_code`` is the process exit status a
    command-line front end should use.
    """

    exit_code = 2

    def __init__(self, *errors: str) -> None:
        lines = [one_line(str(e)) for e in errors] or ["invalid configuration"]
        super().__init__(*lines)
        self.errors: list[str] = lines

    def __str__(self) -> str:
        return self.errors[0]

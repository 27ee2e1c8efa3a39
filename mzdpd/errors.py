"""The exceptions mzdpd raises for bad input or an unrunnable request, one class per layer.

Every one derives from :class:`MzdpdError`, whose message is one line naming the file or
config key concerned and what to do; :mod:`mzdpd.cli` maps them to exit statuses in one place.
Several also derive from the builtin they were before this base existed (``ValueError``,
``RuntimeError``), so code that catches those keeps working. Every warning mzdpd issues (a
result that is usable but suspect) derives from :class:`MzdpdWarning`.
"""

from __future__ import annotations

import unicodedata

__all__ = [
    "ConfigError",
    "EngineError",
    "EstimatorError",
    "ExportError",
    "MDError",
    "MappingError",
    "ModelError",
    "MzdpdError",
    "MzdpdIOError",
    "MzdpdWarning",
    "one_line",
]

_LINE_BREAKS = frozenset("\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")


def one_line(text: object, *, collapse: bool = False) -> str:
    """``str(text)`` made safe to print as one line.

    With ``collapse`` every run of whitespace (line breaks included) first becomes one space:
    for messages from libraries (h5py's span lines) where the spacing means nothing. Then line
    breaks, control characters and lone surrogates left are escaped (``\\x0a``, ``\\u2028``),
    so a name the user wrote (a file name, a TOML key holding a newline) is shown exactly and
    unambiguously. The result never splits into more than one line (``str.splitlines``) and
    can always be encoded as UTF-8.
    """
    text = str(text)
    if collapse:
        text = " ".join(text.split())
    out = []
    for ch in text:
        if ch in _LINE_BREAKS or unicodedata.category(ch) in ("Cc", "Cs", "Zl", "Zp"):
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)


class MzdpdError(Exception):
    """Base of every error mzdpd raises for bad input or a request it cannot carry out."""


class MzdpdWarning(UserWarning):
    """Base of every warning mzdpd issues: the run goes on, but a result is suspect or a later
    step will not be possible; the message says what to check or change."""


class MzdpdIOError(MzdpdError):
    """I/O layer: a file cannot be read or written, or is not what was expected."""


class ConfigError(MzdpdError):
    """Config layer: a scene file is missing, unreadable, not valid TOML or does not match
    the schema.

    ``str(error)`` is the first problem found, on one line:
    ``<file>: <key.path> = <value>: <what is allowed>``. ``error.errors`` lists every problem
    found (each in the same one-line form).
    """

    def __init__(self, *errors: str) -> None:
        lines = [one_line(str(e)) for e in errors] or ["invalid configuration"]
        super().__init__(*lines)
        self.errors: list[str] = lines

    def __str__(self) -> str:
        return self.errors[0]


class MappingError(MzdpdError, ValueError):
    """Mapping layer: a mapping input is inconsistent or unreadable."""


class MDError(MzdpdError, RuntimeError):
    """MD layer: the MD stage cannot run (platform missing, a failed resume...)."""


class ModelError(MzdpdError, ValueError):
    """Model layer: a CG model is inconsistent (unknown bead type, missing pair, non-physical
    table...)."""


class EngineError(MzdpdError, ValueError):
    """DPD layer: the engine cannot run this model on this state (bad shapes, cutoff too
    large...)."""


class EstimatorError(MzdpdError, ValueError):
    """Estimator layer: an estimator cannot work on its input (too few frames, no pairs...)."""


class ExportError(MzdpdIOError):
    """Export layer: a model cannot be written for another engine, or that engine cannot run it."""

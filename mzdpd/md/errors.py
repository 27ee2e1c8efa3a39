"""Errors of the MD stage (importable without OpenMM)."""


class MDError(RuntimeError):
    """The MD stage cannot run (platform missing, a failed resume...); one line, with the fix."""

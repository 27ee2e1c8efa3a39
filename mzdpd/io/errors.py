"""Exceptions raised by :mod:`mzdpd.io`.

Every message is one line that names the file concerned and says what to do about it.
"""


class MzdpdIOError(Exception):
    """Base class of the errors raised while reading or writing mzdpd files."""


class OutputError(MzdpdIOError):
    """An output file or directory cannot be created, written or moved into place."""


class H5MDError(MzdpdIOError):
    """An H5MD file is missing, unreadable or malformed, or data cannot be written to it."""

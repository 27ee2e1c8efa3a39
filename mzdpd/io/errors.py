"""Exceptions raised by :mod:`mzdpd.io` (their base :class:`~mzdpd.errors.MzdpdIOError`).

Every message is one line that names the file concerned and says what to do about it.
"""

from mzdpd.errors import MzdpdIOError, one_line

__all__ = ["H5MDError", "MzdpdIOError", "OutputError", "TableFileError", "hdf5_problem"]


class OutputError(MzdpdIOError):
    """An output file or directory cannot be created, written or moved into place."""


class H5MDError(MzdpdIOError):
    """An H5MD file is missing, unreadable or malformed, or data cannot be written to it."""


class TableFileError(MzdpdIOError):
    """A saved table file (RDF, potentials) is missing, unreadable or not what was expected."""


def hdf5_problem(path, exc: BaseException) -> str:
    """What is wrong with an HDF5 file h5py refused to open, in a few words.

    h5py's messages are long and sometimes span lines; the truncated case (a run killed while
    writing, a copy cut short) is worth saying plainly because the fix is to regenerate it.
    """
    import os
    import re

    text = one_line(exc, collapse=True)
    found = re.search(r"truncated file: eof = (\d+).*?stored_eof = (\d+)", text)
    if found:
        have, want = int(found.group(1)), int(found.group(2))
        return (
            f"truncated: {have} of its {want} bytes are there (a run killed while writing it, "
            "or a copy cut short)"
        )
    if "file signature not found" in text:
        size = os.path.getsize(path) if os.path.isfile(path) else -1
        if size == 0:
            return "empty (0 bytes)"
        return "not an HDF5 file (no HDF5 signature)"
    if isinstance(exc, PermissionError) or "Permission denied" in text:
        return "not readable (permission denied)"
    return f"cannot be read as HDF5 ({text[:200]})"

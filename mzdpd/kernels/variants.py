"""One Python function compiled as several numba kernels (threaded and serial, say).

numba's on-disk cache names an entry by the function's qualified name and file, and its index
key holds the signature and the bytecode but not the compile options: two dispatchers of one
function with ``parallel=True`` and ``parallel=False`` would share, and overwrite, one cache
entry. :func:`renamed` gives each variant a name of its own.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any


def renamed(function: Callable, name: str, namespace: dict[str, Any] | None = None) -> Callable:
    """``function`` under the name ``name``, with the globals ``namespace`` (default: its
    own), for numba to compile as a kernel of its own: the same bytecode, so the same
    arithmetic, whatever the compile options."""
    code = function.__code__.replace(co_name=name, co_qualname=name)
    out = types.FunctionType(
        code,
        function.__globals__ if namespace is None else namespace,
        name,
        function.__defaults__,
    )
    out.__qualname__ = name
    out.__doc__ = function.__doc__
    return out

"""Compiling a module's kernels with numba, with the pure-Python functions as the fallback.

Shared by ``omni_sim._kernels`` (the plant step) and ``omni_allocator._kernels``: the
functions named in ``names`` are replaced in ``namespace`` (the module's globals, so kernels
calling each other resolve the compiled versions) by numba dispatchers, first with the on-disk
cache and then in memory (numba refuses to cache where no cache directory is writable), and
``warm_up`` runs them once so compile errors surface here.  If everything fails the Python
functions are put back.
"""

from __future__ import annotations

import os
from typing import Callable


def compile_kernels(namespace: dict, names: tuple[str, ...], disable_env: str, what: str,
                    warm_up: Callable[[], None]) -> str | None:
    """Compile ``names`` in ``namespace``; None on success, else the reason it did not."""
    if os.environ.get(disable_env, "") not in ("", "0"):
        return f"disabled by {disable_env}"
    try:
        import numba
    except Exception as error:  # ImportError, or a broken llvmlite
        return f"numba not importable ({type(error).__name__}: {error})"
    python_functions = {name: namespace[name] for name in names}
    errors = []
    for cache in (True, False):
        try:
            jit = numba.njit(cache=cache, nogil=True)
            for name, function in python_functions.items():
                namespace[name] = jit(function)
            warm_up()
            return None
        except Exception as error:
            errors.append(f"{type(error).__name__}: {error}")
    namespace.update(python_functions)
    return f"numba failed on the {what} kernel (" + "; ".join(errors) + ")"

"""Compiling a module's kernels with numba, with the pure-Python functions as the fallback.

:class:`KernelLoader` is what each compiled module keeps (``LOADER``): compile once, say why not.

Shared by ``omni_sim._kernels`` (the plant step) and ``omni_allocator._kernels``: the
functions named in ``names`` are replaced in ``namespace`` (the module's globals, so kernels
calling each other resolve the compiled versions) by numba dispatchers, first with the on-disk
cache and then in memory (numba refuses to cache where no cache directory is writable), and
``warm_up`` runs them once so compile errors surface here.  If everything fails the Python
functions are put back.

``depends``: other source files whose compiled functions these kernels call (the onboard
segment calls the plant and allocator kernels).  numba links the callees' machine code into
the caller's cache entry but stamps that entry with the caller's own file only, so an edit of
a callee would leave a stale cached caller; with ``depends`` the stamp covers those files too.
"""

from __future__ import annotations

import hashlib
import os
from typing import Callable, Sequence

_DEPENDS: dict[str, tuple[str, ...]] = {}   # caller source file -> the files it depends on
_LOCATORS_INSTALLED = False


def _install_dependency_locators() -> None:
    """Put cache locators in front of numba's that stamp a registered file with its dependencies."""
    global _LOCATORS_INSTALLED
    if _LOCATORS_INSTALLED:
        return
    from numba.core import caching

    def make(base):
        class DependencyLocator(base):
            def get_source_stamp(self):
                stamps = [super().get_source_stamp()]
                for path in _DEPENDS.get(os.path.abspath(self._py_file), ()):
                    with open(path, "rb") as handle:
                        stamps.append(hashlib.sha256(handle.read()).hexdigest())
                return tuple(stamps)

            @classmethod
            def from_function(cls, py_func, py_file):
                if os.path.abspath(py_file) not in _DEPENDS:
                    return None
                return super().from_function(py_func, py_file)

        DependencyLocator.__name__ = "Dependency" + base.__name__
        return DependencyLocator

    bases = [getattr(caching, name) for name in ("UserProvidedCacheLocator", "InTreeCacheLocator",
                                                 "UserWideCacheLocator") if hasattr(caching, name)]
    impl = getattr(caching, "_CacheImpl", None) or caching.CacheImpl
    impl._locator_classes = [make(base) for base in bases] + list(impl._locator_classes)
    _LOCATORS_INSTALLED = True


class KernelLoader:
    """Compiles a module's kernels once; :meth:`load` returns the compiled ``entry`` or None.

    The one load-once wrapper of the compiled modules (the plant step, the allocator, the rate
    loop's tick, the onboard segment, the observer): the first :meth:`load` loads ``requires``
    (loaders of the kernels these call) first, then compiles ``names`` (:func:`compile_kernels`);
    later calls return the same result.  ``error`` says why there is no compiled kernel (numba
    missing or broken, ``disable_env`` set, a required loader's error).  ``after`` runs once after a
    successful compile (the allocator warms the tick that calls it).
    """

    def __init__(self, namespace: dict, names: tuple[str, ...], entry: str, disable_env: str | tuple[str, ...],
                 what: str, warm_up: Callable[[], None], requires: Sequence["KernelLoader"] = (),
                 depends: Sequence[str] = (), after: Callable[[], None] | None = None) -> None:
        self.namespace, self.names, self.entry = namespace, names, entry
        self.disable_env, self.what, self.warm_up = disable_env, what, warm_up
        self.requires, self.depends, self.after = tuple(requires), tuple(depends), after
        self.error: str | None = None
        self._loaded = False
        self._kernel: Callable | None = None

    def load(self) -> Callable | None:
        if self._loaded:
            return self._kernel
        self._loaded = True
        for required in self.requires:
            if required.load() is None:
                self.error = required.error
                return None
        self.error = compile_kernels(self.namespace, self.names, self.disable_env, self.what, self.warm_up,
                                     self.depends)
        if self.error is not None:
            return None
        self._kernel = self.namespace[self.entry]
        if self.after is not None:
            self.after()
        return self._kernel


def compile_kernels(namespace: dict, names: tuple[str, ...], disable_env: str | tuple[str, ...], what: str,
                    warm_up: Callable[[], None], depends: Sequence[str] = ()) -> str | None:
    """Compile ``names`` in ``namespace``; None on success, else the reason it did not.

    ``disable_env``: the environment variable(s) that, set to anything but "" or "0", keep the
    pure-Python functions instead.
    """
    for name in (disable_env,) if isinstance(disable_env, str) else disable_env:
        if os.environ.get(name, "") not in ("", "0"):
            return f"disabled by {name}"
    try:
        import numba
    except Exception as error:  # ImportError, or a broken llvmlite
        return f"numba not importable ({type(error).__name__}: {error})"
    if depends:
        try:
            _DEPENDS[os.path.abspath(namespace["__file__"])] = tuple(os.path.abspath(p) for p in depends)
            _install_dependency_locators()
        except Exception as error:   # a numba without these internals: no on-disk cache for this module
            _DEPENDS.pop(os.path.abspath(namespace["__file__"]), None)
            caches: tuple[bool, ...] = (False,)
            errors = [f"dependency-aware cache unavailable ({type(error).__name__}: {error})"]
        else:
            caches, errors = (True, False), []
    else:
        caches, errors = (True, False), []
    python_functions = {name: namespace[name] for name in names}
    for cache in caches:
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

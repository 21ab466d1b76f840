"""How the planner's kernel modules (`kernels`, `kernels_team`, `kernels_distance`) are
recorded, compiled, cached and loaded: `registrar` (the `@_kernel(signature)` decorator
of a module), `lazy` (its `_load` and module `__getattr__`), `compile_all` (numba's
`njit(cache=True)` with the recovery from an unreadable cache entry) and `bind_types`
(the signature helpers). No formulas here.

The kernels are compiled — or loaded from numba's cache — on first use, not at import
(importing numba and loading the machine code costs ≈ 0.7 s, which a command that never
plans need not pay): `@_kernel` records each function, and the first lookup of a kernel
on its module (`kernels.weights`, …) compiles all of that module's kernels in definition
order and binds the dispatchers there (`_load`). Explicit signatures: one compiled
version per kernel, whatever the callers' arrays — C- or F-ordered, views, read-only —
which numba converts to these "any layout" types instead of compiling a version per kind.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger("companion.planner.kernels")
#: every module's record of kernels, for flushing all their cache indexes at once
_ALL_PENDING: list[list] = []


def registrar(pending: list, names: set):  # type: ignore[no-untyped-def]
    """A decorator recording (name, function, signature factory, options) in `pending`."""
    _ALL_PENDING.append(pending)

    def kernel(sig=None, **options):  # type: ignore[no-untyped-def]
        def deco(fn):  # type: ignore[no-untyped-def]
            pending.append((fn.__name__, fn, sig, options))
            names.add(fn.__name__)
            return fn
        return deco
    return kernel


def compile_all(namespace: dict, pending: list) -> None:
    """njit every recorded function in order into `namespace`, with the on-disk cache (next
    to its module, else numba's user cache dir), without it when no cache location is
    writable (numba refuses cache=True there)."""
    from numba import njit
    for name, fn, sig, options in pending:
        args = () if sig is None else (sig(),)
        try:
            namespace[name] = njit(*args, cache=True, **options)(fn)  # type: ignore[call-overload]
        except RuntimeError as exc:
            if "cannot cache" not in str(exc):
                raise
            namespace[name] = njit(*args, **options)(fn)  # type: ignore[call-overload]
        except Exception as exc:  # noqa: BLE001 - an unreadable cache entry, see below
            # numba raises (EOFError, UnpicklingError, …) on a truncated or corrupt cache
            # file (an interrupted write; numba issue #10434) instead of recompiling. The
            # bad entry may be a helper this kernel calls (compiled lazily, from its own
            # entry), so empty the cache index of every kernel of every module and compile
            # once more (a real compile error raises again here)
            log.warning("numba cache entry of kernel %s unreadable (%s: %s); rebuilding the "
                        "kernels' cache", name, type(exc).__name__, exc)
            for record in _ALL_PENDING:
                for _, f, _, opts in record:
                    njit(cache=True, **opts)(f)._cache.flush()  # a lazy dispatcher: no compile
            namespace[name] = njit(*args, cache=True, **options)(fn)  # type: ignore[call-overload]


def bind_types(namespace: dict) -> None:
    """Bind the signature helpers (_F8, _B1, _I8, _ro, _rw, _void) into `namespace`."""
    from numba import types

    def ro(ndim, dtype=types.float64):  # type: ignore[no-untyped-def]
        return types.Array(dtype, ndim, "A", readonly=True)

    def rw(ndim, dtype=types.float64):  # type: ignore[no-untyped-def]
        return types.Array(dtype, ndim, "A")

    namespace.update(_F8=types.float64, _B1=types.boolean, _I8=types.int64, _ro=ro, _rw=rw,
                     _void=types.void)


def lazy(namespace: dict, pending: list, names: set,
         before: Any = None) -> tuple[Any, Any]:
    """A kernel module's `_load` (compile, or load from the cache, its recorded kernels
    into `namespace` once, after `before(namespace)`) and its module `__getattr__` (the
    first lookup of one of `names` loads them)."""
    def load() -> None:
        if namespace["_LOADED"]:
            return
        if before is not None:
            before(namespace)
        bind_types(namespace)
        compile_all(namespace, pending)
        namespace["_LOADED"] = True

    def module_getattr(name: str) -> object:
        if name in names and not namespace["_LOADED"]:
            load()
            return namespace[name]
        raise AttributeError(f"module {namespace['__name__']!r} has no attribute {name!r}")
    return load, module_getattr

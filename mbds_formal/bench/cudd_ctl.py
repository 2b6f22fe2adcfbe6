"""Two CUDD reordering controls that dd.cudd does not wrap, for measurement only.

``dd.cudd``'s ``configure(reordering=True)`` always asks CUDD for group sifting,
and the number of live nodes at which CUDD next reorders (4004 in a fresh
manager, CUDD's ``DD_FIRST_REORDER``; after each reordering CUDD sets a new one
from the live nodes) cannot be set from Python. ``mbds bench gr1 --reorder-method
NAME --first-reorder N`` measures what these two choices do to our GR(1) solver.
The solver as shipped uses neither: it keeps dd.cudd's group sifting and CUDD's
threshold.

CUDD's own functions are called through :mod:`ctypes`, on the symbols that
dd.cudd's extension module exports. The ``DdManager`` pointer is read from the
``dd.cudd.BDD`` object, whose C layout is fixed by dd's Cython source: the
object header, the Cython method table, then the manager. That layout is only
trusted for the dd versions listed in :data:`KNOWN_DD`, and only when the
object's size matches it; the pointer is then checked against the variable count
CUDD reports before anything is changed. Anything else raises
:class:`CuddControlError`.
"""

from __future__ import annotations

import ctypes
import functools
from typing import Any

__all__ = [
    "METHODS",
    "CuddControlError",
    "set_reordering",
    "reordering_method",
    "next_reordering",
    "reorderings",
]

#: CUDD's ``Cudd_ReorderingType`` values by the names the option takes. CUDD's
#: linear sifting (``CUDD_REORDER_LINEAR``) is left out: it applies linear
#: transformations to the variables, and dd.cudd's quantification then fails
#: ("Can only abstract positive cubes"); exact reordering is exponential.
METHODS: dict[str, int] = {
    "random": 2,
    "random-pivot": 3,
    "sift": 4,
    "sift-converge": 5,
    "symm-sift": 6,
    "symm-sift-converge": 7,
    "window2": 8,
    "window3": 9,
    "window4": 10,
    "window2-converge": 11,
    "window3-converge": 12,
    "window4-converge": 13,
    "group-sift": 14,
    "group-sift-converge": 15,
    "annealing": 16,
    "genetic": 17,
    "lazy-sift": 20,
}

#: dd versions whose ``dd.cudd.BDD`` layout this module knows.
KNOWN_DD = ("0.6.0",)
# PyObject header (16 bytes), the Cython vtable pointer, the DdManager pointer,
# then three object fields (vars, _index_of_var, _var_with_index).
_MANAGER_OFFSET = 24
_BDD_BASICSIZE = 56


class CuddControlError(RuntimeError):
    """The CUDD controls cannot be reached safely on this installation."""


@functools.cache
def _lib() -> ctypes.CDLL:
    """dd.cudd's extension as a ctypes library, with the signatures used here (loaded once)."""
    import dd.cudd

    lib = ctypes.CDLL(dd.cudd.__file__)
    lib.Cudd_ReadSize.argtypes = [ctypes.c_void_p]
    lib.Cudd_ReadSize.restype = ctypes.c_int
    lib.Cudd_AutodynEnable.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.Cudd_AutodynEnable.restype = None
    lib.Cudd_ReorderingStatus.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int)]
    lib.Cudd_ReorderingStatus.restype = ctypes.c_int
    lib.Cudd_SetNextReordering.argtypes = [ctypes.c_void_p, ctypes.c_uint]
    lib.Cudd_SetNextReordering.restype = None
    lib.Cudd_ReadNextReordering.argtypes = [ctypes.c_void_p]
    lib.Cudd_ReadNextReordering.restype = ctypes.c_uint
    lib.Cudd_ReadReorderings.argtypes = [ctypes.c_void_p]
    lib.Cudd_ReadReorderings.restype = ctypes.c_uint
    return lib


def _manager(bdd: Any) -> tuple[ctypes.CDLL, int]:
    import dd
    import dd.cudd

    if not isinstance(bdd, dd.cudd.BDD):
        raise CuddControlError("the CUDD controls need a dd.cudd manager")
    version = getattr(dd, "__version__", "?")
    if version not in KNOWN_DD or type(bdd).__basicsize__ != _BDD_BASICSIZE:
        raise CuddControlError(
            f"dd {version}: the layout of dd.cudd.BDD is not known to mbds_formal "
            f"(known: dd {', '.join(KNOWN_DD)}); run without the CUDD controls"
        )
    ptr = ctypes.c_void_p.from_address(id(bdd) + _MANAGER_OFFSET).value
    if not ptr:
        raise CuddControlError("dd.cudd.BDD holds no CUDD manager")
    lib = _lib()
    if lib.Cudd_ReadSize(ptr) != bdd._number_of_cudd_vars():
        raise CuddControlError("the CUDD manager read from dd.cudd.BDD does not match it")
    return lib, ptr


def set_reordering(bdd: Any, *, method: str | None = None, first: int | None = None) -> None:
    """Turn CUDD's dynamic reordering on with ``method`` and/or set its next threshold.

    ``method`` is one of :data:`METHODS`; ``first`` is the number of live nodes
    at which CUDD reorders next. With ``method`` set, reordering is enabled;
    a later ``bdd.configure(reordering=True)`` would switch back to group
    sifting, so callers that enable reordering themselves must first check
    ``bdd.configure()["reordering"]`` (as :func:`~mbds_formal.games.gr1.solve_gr1` does).
    """
    if method is not None and method not in METHODS:
        raise CuddControlError(
            f"unknown reordering method {method!r}; choose one of {', '.join(METHODS)}"
        )
    lib, ptr = _manager(bdd)
    if method is not None:
        lib.Cudd_AutodynEnable(ptr, METHODS[method])
    if first is not None:
        lib.Cudd_SetNextReordering(ptr, first)


def reordering_method(bdd: Any) -> str | None:
    """The method CUDD's dynamic reordering uses now; ``None`` when it is off."""
    lib, ptr = _manager(bdd)
    m = ctypes.c_int(0)
    on = lib.Cudd_ReorderingStatus(ptr, ctypes.byref(m))
    if not on:
        return None
    names = {v: k for k, v in METHODS.items()}
    return names.get(m.value, str(m.value))


def next_reordering(bdd: Any) -> int:
    """The number of live nodes at which CUDD reorders next."""
    lib, ptr = _manager(bdd)
    return int(lib.Cudd_ReadNextReordering(ptr))


def reorderings(bdd: Any) -> int:
    """How many times CUDD has reordered ``bdd``'s variables so far."""
    lib, ptr = _manager(bdd)
    return int(lib.Cudd_ReadReorderings(ptr))

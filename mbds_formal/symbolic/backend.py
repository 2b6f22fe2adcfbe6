"""The BDD backends: ``dd.cudd`` by default, ``dd.autoref`` as the fallback.

This module (with the rest of :mod:`mbds_formal.symbolic`) is the only place
that imports ``dd``. :class:`BDDManager` is the written interface both
backends satisfy (the subset of ``dd._abc.BDD`` that mbds-formal uses);
:func:`new_manager` picks one.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import Any, Literal, Protocol, TypeAlias

from mbds_formal.errors import BackendError

__all__ = [
    "BDDManager",
    "BDDNode",
    "BackendName",
    "new_manager",
    "available_backends",
    "backend_name",
    "and_exists",
    "node_count",
    "peak_nodes",
]

BDDNode: TypeAlias = Any
"""A BDD node of the manager's backend (``dd.cudd.Function`` or ``dd.autoref.Function``)."""

BackendName: TypeAlias = Literal["cudd", "autoref"]


class BDDManager(Protocol):
    """What mbds-formal uses of a ``dd`` BDD manager (both backends satisfy it)."""

    vars: Any
    true: BDDNode
    false: BDDNode

    def declare(self, *names: str) -> None: ...
    def var(self, name: str) -> BDDNode: ...
    def level_of_var(self, name: str) -> int: ...
    def var_at_level(self, level: int) -> str: ...
    def add_expr(self, expr: str) -> BDDNode: ...
    def to_expr(self, u: BDDNode) -> str: ...
    def apply(
        self, op: str, u: BDDNode, v: BDDNode | None = None, w: BDDNode | None = None
    ) -> BDDNode: ...
    def exist(self, qvars: Iterable[str], u: BDDNode) -> BDDNode: ...
    def forall(self, qvars: Iterable[str], u: BDDNode) -> BDDNode: ...
    def let(self, definitions: Mapping[str, Any], u: BDDNode) -> BDDNode: ...
    def support(self, u: BDDNode, as_levels: bool = False) -> set[str]: ...
    def pick(self, u: BDDNode, care_vars: set[str] | None = None) -> dict[str, bool] | None: ...
    def pick_iter(
        self, u: BDDNode, care_vars: set[str] | None = None
    ) -> Iterator[dict[str, bool]]: ...
    def count(self, u: BDDNode, nvars: int | None = None) -> int: ...
    def succ(self, u: BDDNode) -> tuple[int, BDDNode | None, BDDNode | None]: ...
    def reorder(self, var_order: Mapping[str, int] | None = None) -> None: ...
    def configure(self, **kw: Any) -> dict[str, Any]: ...


def available_backends() -> list[BackendName]:
    """The backends that import on this machine, preferred first."""
    out: list[BackendName] = []
    try:
        import dd.cudd  # noqa: F401

        out.append("cudd")
    except ImportError:
        pass
    try:
        import dd.autoref  # noqa: F401

        out.append("autoref")
    except ImportError:
        pass
    return out


#: How much a BDD may grow while CUDD sifts one variable before it stops moving it
#: (CUDD's default is 1.2). Tighter sifting is cheaper and, on the GR(1) corpus,
#: leaves better orders: our GR(1) solver alone over the corpus, with 1.05 against
#: 1.2, solved genbuf_50 in 6.5 s against 40 s and genbuf_60 in 27 s against 43 s,
#: and lost at most 2x elsewhere (jcss12_6..8, synt15_20); see docs/benchmarks.md.
SIFT_MAX_GROWTH = 1.05


def new_manager(
    backend: BackendName | None = None,
    *,
    reordering: bool = False,
    memory_estimate: int | None = None,
) -> BDDManager:
    """A fresh BDD manager.

    Args:
        backend: ``"cudd"`` or ``"autoref"``; ``None`` picks ``dd.cudd`` when it
            imports, else ``dd.autoref``.
        reordering: enable dynamic variable reordering (off by default, so that
            the interleaved order chosen by the caller is kept).
        memory_estimate: cudd only: bytes to size the manager for, with a small
            initial cache (CUDD still grows its tables on demand). ``dd.cudd``'s
            default reserves memory for a 1 GiB workload, which costs several
            milliseconds per manager: too much for many small games. Ignored by
            autoref.

    Raises:
        BackendError: the requested backend does not import.
    """
    if backend is None:
        names = available_backends()
        if not names:
            raise BackendError("no BDD backend: install dd (pip install dd)")
        backend = names[0]
    if backend == "cudd":
        try:
            import dd.cudd as mod
        except ImportError as e:
            raise BackendError(
                "dd.cudd is not available; use --backend autoref or install dd with CUDD"
            ) from e
        if memory_estimate is None:
            bdd = mod.BDD()
        else:
            cache = 1 << max(10, min(18, (memory_estimate >> 11).bit_length()))
            bdd = mod.BDD(memory_estimate=memory_estimate, initial_cache_size=cache)
    elif backend == "autoref":
        import dd.autoref as mod2

        bdd = mod2.BDD()
    else:
        raise BackendError(f"unknown BDD backend {backend!r}; choose cudd or autoref")
    if backend == "cudd":
        bdd.configure(max_growth=SIFT_MAX_GROWTH)
    bdd.configure(reordering=reordering)
    return bdd  # type: ignore[no-any-return]


# ------------------------------------------------------------ backend-specific ops
# The two backends differ in how they quantify over a conjunction: dd.cudd has
# a fused ``and_exists`` (CUDD's AndAbstract), dd.autoref does not. These helpers
# hide the difference; callers never branch on the backend themselves.


def backend_name(bdd: BDDManager) -> BackendName:
    """``"cudd"`` or ``"autoref"`` for a manager made by :func:`new_manager`."""
    mod = type(bdd).__module__
    return "cudd" if mod.startswith("dd.cudd") else "autoref"


def and_exists(bdd: BDDManager, u: BDDNode, v: BDDNode, qvars: Iterable[str]) -> BDDNode:
    r"""``\E qvars: u /\ v`` in one pass where the backend can (CUDD's AndAbstract)."""
    qvars = set(qvars)
    if not qvars:
        return u & v
    if backend_name(bdd) == "cudd":
        import dd.cudd as mod

        return mod.and_exists(u, v, qvars)
    return bdd.exist(qvars, u & v)


def node_count(bdd: BDDManager) -> int:
    """Live nodes in the manager (for statistics)."""
    return len(bdd)  # type: ignore[arg-type]


def peak_nodes(bdd: BDDManager) -> int | None:
    """Peak node count of the manager, where the backend reports it (CUDD), else ``None``."""
    if backend_name(bdd) == "cudd":
        import warnings

        with warnings.catch_warnings():  # dd warns about a unit change of 'mem'
            warnings.simplefilter("ignore")
            stats = bdd.statistics()  # type: ignore[attr-defined]
        return int(stats.get("peak_live_nodes") or stats.get("peak_nodes") or 0)
    return None

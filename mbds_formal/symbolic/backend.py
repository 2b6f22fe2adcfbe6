"""The BDD backends: ``dd.cudd`` by default, ``dd.autoref`` as the fallback.

This module (with the rest of :mod:`mbds_formal.symbolic`) is the only place
that imports ``dd``. :class:`BDDManager` is the written interface both
backends satisfy (the subset of ``dd._abc.BDD`` that mbds-formal uses);
:func:`new_manager` picks one.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, Literal, Protocol, TypeAlias, TypeVar

from mbds_formal.errors import BackendError, MbdsError

__all__ = [
    "BDDManager",
    "BDDNode",
    "BackendName",
    "new_manager",
    "available_backends",
    "backend_name",
    "and_exists",
    "conjoin",
    "drops_frames_on_error",
    "node_count",
    "peak_nodes",
]


class BDDNode(Protocol):
    """A BDD node of the manager's backend (``dd.cudd.Function`` or ``dd.autoref.Function``).

    The part of ``dd``'s ``Function`` that mbds-formal uses: the Boolean operators,
    hashing and equality (canonical nodes: equal functions are equal nodes), and the
    structure accessors the explicit views walk (``var``, ``low``, ``high``,
    ``negated``). Written out so that mypy checks the BDD layer.
    """

    # ``var``, ``low`` and ``high`` are ``None`` on the constants; every caller tests
    # for a constant (``u == bdd.true`` / ``bdd.false``) before it reads them, so they
    # are typed for the non-constant nodes that code sees.
    @property
    def var(self) -> str: ...
    @property
    def level(self) -> int: ...
    @property
    def low(self) -> BDDNode: ...
    @property
    def high(self) -> BDDNode: ...
    @property
    def bdd(self) -> BDDManager: ...
    @property
    def negated(self) -> bool: ...
    @property
    def dag_size(self) -> int: ...
    @property
    def support(self) -> set[str]: ...

    def __and__(self, other: BDDNode) -> BDDNode: ...
    def __or__(self, other: BDDNode) -> BDDNode: ...
    def __xor__(self, other: BDDNode) -> BDDNode: ...
    def __invert__(self) -> BDDNode: ...
    def __eq__(self, other: object) -> bool: ...
    def __ne__(self, other: object) -> bool: ...
    def __hash__(self) -> int: ...
    def __int__(self) -> int: ...
    def __len__(self) -> int: ...
    def implies(self, other: BDDNode) -> BDDNode: ...
    def equiv(self, other: BDDNode) -> BDDNode: ...
    def count(self, nvars: int | None = None) -> int: ...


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
    return bdd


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


_F = TypeVar("_F", bound=Callable[..., Any])


def drops_frames_on_error(fn: _F) -> _F:
    """Decorate a function that builds BDDs so that its errors do not keep them alive.

    An exception's traceback holds the frames it passed through, and with them every
    BDD node those frames held. When such an exception is kept (a test's
    ``pytest.raises``, a CLI that prints it), the nodes can outlive their manager,
    and ``dd.cudd`` complains when a manager dies before its nodes. This is the one
    place that handles it: a :class:`~mbds_formal.errors.MbdsError` escaping ``fn`` is
    raised again *outside* the frames of ``fn``, with their traceback dropped (the
    error's message, position and hint are all it needs).
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except MbdsError as e:
            err = e.with_traceback(None)
            err.__context__ = None
        raise err

    return wrapper  # type: ignore[return-value]


def conjoin(bdd: BDDManager, us: Iterable[BDDNode]) -> BDDNode:
    """The conjunction of ``us`` (``bdd.true`` for none): the one BDD conjunction helper."""
    u = bdd.true
    for v in us:
        u &= v
    return u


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

"""Hypothesis strategies shared by the test suites: random LTL formulas (ASTs)."""

from __future__ import annotations

from hypothesis import strategies as st

from mbds_formal.ltl.ast import AP, BinOp, Bounded, Const, Formula, Not, UnOp

__all__ = ["formulas", "safety_formulas", "props"]

props = st.sampled_from([AP("a"), AP("b"), AP("c")])


def formulas(
    aps: st.SearchStrategy[Formula] = props, *, max_leaves: int = 8, bounded: bool = True
) -> st.SearchStrategy[Formula]:
    """Arbitrary LTL formulas over ``aps`` (all operators, including bounded sugar)."""
    leaves = st.one_of(aps, st.builds(Const, st.booleans()))

    def extend(sub: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        parts = [
            st.builds(Not, sub),
            st.builds(UnOp, st.sampled_from(["X", "F", "G", "X[!]"]), sub),
            st.builds(
                BinOp,
                st.sampled_from(["&", "|", "->", "<->", "xor", "U", "W", "R", "M"]),
                sub,
                sub,
            ),
        ]
        if bounded:
            parts.append(
                st.integers(0, 3).flatmap(
                    lambda lo: st.builds(
                        Bounded,
                        st.sampled_from(["F", "G"]),
                        st.just(lo),
                        st.integers(lo, lo + 2),
                        sub,
                    )
                )
            )
            parts.append(
                st.integers(0, 3).flatmap(
                    lambda n: st.builds(Bounded, st.just("X"), st.just(n), st.just(n), sub)
                )
            )
        return st.one_of(*parts)

    return st.recursive(leaves, extend, max_leaves=max_leaves)


def safety_formulas(
    aps: st.SearchStrategy[Formula] = props, *, max_leaves: int = 6, bounded: bool = True
) -> st.SearchStrategy[Formula]:
    """Syntactic safety formulas in negation normal form over ``aps``.

    Built from literals with ``& | X G W R`` (and ``X[n]``, ``G[a..b]``, and
    ``F[a..b]``, which is bounded and so safety).
    """
    lits = st.one_of(aps, st.builds(Not, aps), st.builds(Const, st.booleans()))

    def extend(sub: st.SearchStrategy[Formula]) -> st.SearchStrategy[Formula]:
        parts = [
            st.builds(UnOp, st.sampled_from(["X", "G"]), sub),
            st.builds(BinOp, st.sampled_from(["&", "|", "W", "R"]), sub, sub),
        ]
        if bounded:
            parts.append(
                st.integers(0, 2).flatmap(
                    lambda lo: st.builds(
                        Bounded,
                        st.sampled_from(["F", "G"]),
                        st.just(lo),
                        st.integers(lo, lo + 2),
                        sub,
                    )
                )
            )
        return st.one_of(*parts)

    return st.recursive(lits, extend, max_leaves=max_leaves)

"""The search over pair constraints (:mod:`mbds_formal.envs.pairwise`): bucket elimination,
the branch and bound, and the level-by-level :func:`~mbds_formal.shields.kstep.nearest`
give the same answer on generated groups; arc consistency keeps every action of a safe
joint action; the particle tables' quick test never drops a constraining pair.
"""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs import pairwise, spread_v0
from mbds_formal.envs.particle_abstraction import PairwiseTables
from mbds_formal.shields.kstep import nearest

ACTIONS = (0, 1, 2, 3, 4, 5)


class RandomPairs(pairwise.PairConstraintTables):
    """Pair constraints handed in, one table per pair (the state is ignored)."""

    k = 1

    def __init__(self, size: int, cons: pairwise.Constraints) -> None:
        super().__init__(ACTIONS, size)
        self.cons = cons

    def constraints(self, t: int, local: tuple) -> pairwise.Constraints:
        return self.cons


@st.composite
def groups(draw: st.DrawFn, max_size: int, density: float) -> tuple:
    """A group of ``2..max_size`` agents with random pair tables on a random set of pairs
    (each pair constrained with probability about ``density``), a proposal and ranks."""
    size = draw(st.integers(2, max_size))
    cons = {}
    for pair in itertools.combinations(range(size), 2):
        if draw(st.floats(0, 1)) < density:
            # mostly permissive tables, as the particle worlds' are: a few forbidden pairs
            bad = draw(
                st.sets(st.tuples(st.sampled_from(ACTIONS), st.sampled_from(ACTIONS)), max_size=30)
            )
            cons[pair] = frozenset(itertools.product(ACTIONS, ACTIONS)) - bad
    proposal = tuple(draw(st.sampled_from(ACTIONS)) for _ in range(size))
    order = draw(st.permutations(ACTIONS))
    ranks = [{a: r for r, a in enumerate(order)} for _ in range(size)]
    return size, cons, proposal, ranks


def _answers(size: int, cons: pairwise.Constraints, proposal: tuple, ranks: list) -> tuple:
    tab = RandomPairs(size, cons)
    doms, adj, ok = tab._pruned(0, ())
    if not ok:
        return tab, None, None, None
    elim = tab.eliminate(cons, list(doms), proposal, ranks)
    bnb = tab.branch_and_bound(list(doms), adj, proposal, ranks)
    return tab, elim, bnb, tab.nearest(0, (), proposal, ranks)


@settings(max_examples=300, deadline=None)
@given(groups(5, 0.6))
def test_elimination_and_branch_and_bound_pick_what_nearest_picks(case: tuple) -> None:
    """Small groups: both searches equal the level-by-level ``nearest`` over the same
    constraints (brute force), and ``None`` means no joint action meets them all."""
    size, cons, proposal, ranks = case
    tab, elim, bnb, got = _answers(size, cons, proposal, ranks)
    every = [j for j in itertools.product(ACTIONS, repeat=size) if tab.safe(0, (), j)]
    if not every:
        assert got is None and elim in (None, pairwise._TOO_WIDE) and bnb is None
        return
    want = nearest(proposal, set(every), ranks)
    assert got == want
    assert bnb == want
    assert elim in (want, pairwise._TOO_WIDE)
    # arc consistency keeps every action of every safe joint action
    cands = tab.candidates(0, ())
    assert all(j[i] in cands[i] for j in every for i in range(size))


@settings(max_examples=200, deadline=None)
@given(groups(12, 0.2))
def test_elimination_equals_branch_and_bound_on_large_sparse_groups(case: tuple) -> None:
    """Groups of up to 12 agents with sparse constraints (as the particle worlds' crowds
    have: about one constrained pair per agent): the two searches agree."""
    size, cons, proposal, ranks = case
    _tab, elim, bnb, got = _answers(size, cons, proposal, ranks)
    if elim is not pairwise._TOO_WIDE:
        assert elim == bnb == got


def test_dense_groups_fall_back_to_branch_and_bound() -> None:
    """A group of 7 with every pair constrained is wider than the elimination allows:
    ``nearest`` falls back to the branch and bound, and still picks the brute-force answer."""
    size = 7
    # agents i and i+1 may not both go "up" (4); everyone else is unconstrained in pairs
    ban = frozenset(itertools.product(ACTIONS, ACTIONS)) - {(4, 4)}
    cons = {pair: ban for pair in itertools.combinations(range(size), 2)}
    ranks = [{a: a for a in ACTIONS} for _ in range(size)]
    proposal = (4,) * size
    tab = RandomPairs(size, cons)
    doms, _adj, ok = tab._pruned(0, ())
    assert ok
    assert tab.eliminate(cons, doms, proposal, ranks) is pairwise._TOO_WIDE
    got = tab.nearest(0, (), proposal, ranks)
    assert got == (0, 0, 0, 0, 0, 0, 4)  # six changed, to rank 0; the last keeps its own


ENV = spread_v0.parallel_env(N=2)
MODEL = ENV.abstraction.model


def _unconstrained(tab: PairwiseTables, j: int, p: tuple, v0: tuple, v1: tuple) -> bool:
    """The group tables' quick test for one pair: the relative box of the two agents'
    :meth:`PairwiseTables.extent` boxes is safe."""
    b0, b1 = tab.extent(j, v0), tab.extent(j, v1)
    if b0 is None or b1 is None:
        return False
    return tab._box_safe(
        (p[0] + b1[0] - b0[1], p[0] + b1[1] - b0[0]),
        (p[1] + b1[2] - b0[3], p[1] + b1[3] - b0[2]),
    )


@settings(max_examples=400, deadline=None)
@given(
    st.booleans(),
    st.integers(1, 2),
    st.tuples(st.integers(-14, 14), st.integers(-14, 14)),
    st.tuples(st.integers(-MODEL.nv, MODEL.nv), st.integers(-MODEL.nv, MODEL.nv)),
    st.tuples(st.integers(-MODEL.nv, MODEL.nv), st.integers(-MODEL.nv, MODEL.nv)),
)
def test_unconstrained_pairs_allow_every_joint_action(terminal, j, p, v0, v1) -> None:
    """Wherever the quick test says a pair constrains nothing, its table allows all 36
    ``(a, b)`` (the group tables drop such pairs without computing them)."""
    tab = PairwiseTables(MODEL, 2, terminal=terminal)
    if _unconstrained(tab, j, p, v0, v1):
        assert len(tab.pair(j, p, v0, v1)) == len(ACTIONS) ** 2


def test_the_quick_test_fires() -> None:
    """The quick test is not vacuous: far pairs pass it, touching pairs do not."""
    for terminal in (False, True):
        tab = PairwiseTables(MODEL, 2, terminal=terminal)
        assert _unconstrained(tab, 2, (14, 14), (0, 0), (0, 0))
        assert not _unconstrained(tab, 2, (0, 1), (0, 0), (0, 0))


@settings(max_examples=150, deadline=None)
@given(
    st.booleans(),
    st.integers(0, 1),
    st.lists(
        st.tuples(
            st.integers(-8, 8),
            st.integers(-8, 8),
            st.integers(-MODEL.nv, MODEL.nv),
            st.integers(-MODEL.nv, MODEL.nv),
        ),
        min_size=2,
        max_size=6,
    ),
)
def test_group_constraints_are_every_constraining_pair(terminal, t, agents) -> None:
    """A group's constraints (pairs left out at once where their extents cannot touch)
    are exactly the pairs whose own table forbids something, each with that table."""
    from mbds_formal.envs.particle_abstraction import GroupTables

    tab = PairwiseTables(MODEL, 2, terminal=terminal)
    group = GroupTables(tab, len(agents))
    local = tuple(v for a in agents for v in a)
    want = {}
    for i, n in itertools.combinations(range(len(agents)), 2):
        (xi, yi, vxi, vyi), (xn, yn, vxn, vyn) = agents[i], agents[n]
        ok = tab.pair(2 - t, (xn - xi, yn - yi), (vxi, vyi), (vxn, vyn))
        if len(ok) < len(ACTIONS) ** 2:
            want[(i, n)] = ok
    assert group.constraints(t, local) == want

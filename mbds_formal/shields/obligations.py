"""A spec's guarantees as *obligations*: one safety automaton per guarantee instance.

This is where a spec file meets an abstraction (the paper's product ``A^S x A^e``
starts here). :func:`compile_spec` splits every guarantee into its *instances*
(the conjuncts a ``forall`` expands to, and ``G(a & b)`` into ``G a``, ``G b``),
checks that every atom is over the abstraction's state variables with the
abstraction's domains (``file:line:col`` errors otherwise), finds the agents each
instance mentions, and translates each instance to its minimal safety automaton
(:func:`mbds_formal.automata.translate`). An :class:`Obligation` then has one of
three kinds, which decide how the shield game carries it:

- ``invariant`` — ``G φ`` with ``φ`` a state formula: a state predicate of the game;
- ``step`` — ``G φ`` with ``φ`` a formula with one ``X``: a transition predicate;
- ``monitor`` — any other syntactic-safety formula (bounded dwell, bounded
  response, ordering): its automaton state becomes a finite-domain game variable
  ``_q{index}`` owned by the shield, stepped on the labelling of every next state.

An invariant that the abstraction's own safety predicate already implies (the
gridworld's "no collision, no obstacle" written as a spec file) is marked
``implied``: the shield game needs nothing for it, so such specs cost nothing.

The explicit view (:meth:`Obligation.step`, :class:`ObligationTracker`) steps the
automata on valuations of the abstraction's variables, with the automaton's own
guards and an interpreter of atoms shared with the explicit reference solver:
never the shield's BDDs. Trace semantics: the automaton reads the state after
every step, starting with the initial state; an instance is violated when its
automaton reaches the rejecting sink.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from mbds_formal.automata.dfa import SafetyAutomaton, StateId
from mbds_formal.automata.translate import translate
from mbds_formal.envs.abstraction import AgentId, FiniteAbstraction, Group, State, all_agents
from mbds_formal.errors import MbdsError, ShieldError
from mbds_formal.games.explicit import eval_formula
from mbds_formal.ltl.ast import (
    BinOp,
    Cmp,
    Formula,
    Pos,
    UnOp,
    Var,
    atoms,
    variables_of,
)
from mbds_formal.ltl.classify import check_safety, conjuncts, gr1_kind
from mbds_formal.ltl.spec import Spec
from mbds_formal.symbolic.backend import new_manager
from mbds_formal.symbolic.care import care_set
from mbds_formal.symbolic.context import SymbolicContext

__all__ = [
    "Obligation",
    "ObligationKind",
    "CompiledSpec",
    "ObligationTracker",
    "compile_spec",
    "instances",
    "Memory",
]

ObligationKind = Literal["invariant", "step", "monitor"]
Memory = tuple[StateId, ...]
"""The automaton states of a sequence of monitor obligations."""


def instances(f: Formula) -> list[Formula]:
    """The conjuncts of ``f``, with ``G`` distributed over conjunctions (``G(a & b)``
    gives ``G a``, ``G b``): each one is one obligation."""
    out: list[Formula] = []
    todo = list(reversed(conjuncts(f)))
    while todo:
        c = todo.pop()
        if isinstance(c, UnOp) and c.op == "G":
            parts = conjuncts(c.arg)
            if len(parts) > 1:
                todo.extend(reversed([UnOp("G", p, c.pos) for p in parts]))
                continue
        out.append(c)
    return out


def _merged_invariants(parts: list[Formula], owner: Mapping[str, AgentId]) -> list[Formula]:
    """Join the state invariants ``G a``, ``G b`` of one guarantee over the same agents into
    ``G(a & b)`` (one automaton, one name: ``no_obstacle[2]`` rather than one obligation
    per obstacle cell), in order of first occurrence; other instances stay as they are."""
    out: list[Formula] = []
    where: dict[tuple[int, ...], int] = {}
    for f in parts:
        if gr1_kind(f) == "invariant" and isinstance(f, UnOp):
            names = variables_of(f)
            if names <= set(owner):
                agents = tuple(sorted({owner[n] for n in names}))
                at = where.get(agents)
                if at is not None:
                    prev = out[at]
                    assert isinstance(prev, UnOp), prev
                    out[at] = UnOp("G", BinOp("&", prev.arg, f.arg, f.arg.pos), prev.pos)
                    continue
                where[agents] = len(out)
        out.append(f)
    return out


def _relative(atom_list: Iterable[Formula]) -> bool:
    """Every atom compares two variables for (in)equality: the atom means the same after
    the whole configuration is translated (no constant cell, no arithmetic)."""
    for a in atom_list:
        if not (
            isinstance(a, Cmp)
            and a.op in ("=", "!=")
            and isinstance(a.lhs, Var)
            and isinstance(a.rhs, Var)
        ):
            return False
    return True


@dataclass(eq=False)
class Obligation:
    """One guarantee instance, with its automaton and the agents it mentions.

    Attributes:
        index: its number in the compiled spec (monitor variables are ``_q{index}``).
        name: ``guarantee[agents]`` (``#n`` appended when one guarantee has several
            instances over the same agents).
        guarantee: the name of the guarantee it comes from.
        formula: the instance.
        agents: the agents whose variables it mentions (sorted).
        kind: ``invariant``, ``step`` or ``monitor`` (module docstring).
        automaton: its minimal safety automaton (reads the state after every step).
        implied: implied by the abstraction's own safety predicate (an invariant only).
        relative: its atoms only compare agents' variables with each other, so the
            obligation is invariant under translating the configuration.
        pos: where the guarantee is written.
    """

    index: int
    name: str
    guarantee: str
    formula: Formula
    agents: Group
    kind: ObligationKind
    automaton: SafetyAutomaton
    implied: bool
    relative: bool
    pos: Pos
    file: str
    variables: tuple[str, ...] = ()
    _memo: dict = field(default_factory=dict, repr=False)

    @property
    def body(self) -> Formula:
        """``φ`` of an ``invariant`` or ``step`` obligation ``G φ``."""
        assert isinstance(self.formula, UnOp) and self.formula.op == "G", self.formula
        return self.formula.arg

    @property
    def sink(self) -> StateId | None:
        return self.automaton.sink

    def start(self, valuation: Mapping[str, object]) -> StateId:
        """The automaton state after reading the first state."""
        return self.step(self.automaton.initial, valuation)

    def step(self, q: StateId, valuation: Mapping[str, object]) -> StateId:
        """The automaton state after reading one more state (given by the values of the
        abstraction's variables; only this obligation's variables are read)."""
        key = (q, *(valuation[v] for v in self.variables))
        hit = self._memo.get(key)
        if hit is None:
            aut = self.automaton
            letter = [bool(eval_formula(a, valuation)) for a in aut.atoms]  # type: ignore[arg-type]
            hit = aut.step(q, letter)
            if len(self._memo) > 1 << 16:
                self._memo.clear()
            self._memo[key] = hit
        return hit

    def violated(self, q: StateId) -> bool:
        return q == self.automaton.sink

    def where(self) -> str:
        return f"{self.file}:{self.pos.line}:{self.pos.col}"


@dataclass
class CompiledSpec:
    """A spec's obligations for one abstraction.

    Attributes:
        file: the spec file.
        obligations: every instance, in file order (``obligations[i].index == i``).
    """

    file: str
    obligations: list[Obligation]

    def carried(self, group: Sequence[AgentId], *, builtin: bool = True) -> list[Obligation]:
        """The obligations a shield for ``group`` carries: those whose agents all lie in
        the group (with ``builtin``, minus those the built-in predicate implies)."""
        g = set(group)
        return [o for o in self.obligations if set(o.agents) <= g and not (builtin and o.implied)]

    def monitors(self) -> list[Obligation]:
        """The obligations with memory (their automaton state is a game variable)."""
        return [o for o in self.obligations if o.kind == "monitor"]

    def coupling(self, *, builtin: bool = True) -> list[Obligation]:
        """Obligations over two or more agents that distance clustering does not cover:
        everything but invariants the built-in predicate implies. Dynamic shielding
        merges their agents' groups whenever they can be violated soon."""
        return [o for o in self.obligations if len(o.agents) > 1 and not (builtin and o.implied)]


def _position(node: object, fallback: Pos) -> Pos:
    pos = getattr(node, "pos", None)
    return pos if isinstance(pos, Pos) else fallback


def compile_spec(
    spec: Spec,
    abstraction: FiniteAbstraction,
    *,
    builtin: bool = True,
) -> CompiledSpec:
    """Split a spec's guarantees into obligations over ``abstraction`` (module docstring).

    Args:
        spec: a parsed spec of guarantees (no assumptions: a shield has no environment
            assumptions to rely on).
        abstraction: the abstraction whose state variables the atoms must name.
        builtin: mark invariants implied by the abstraction's own safety predicate.

    Raises:
        ShieldError: (positioned ``file:line:col``) an assumption, a guarantee that is not
            syntactic safety, an atom over a variable that is not a state variable of
            the abstraction, a domain that differs from the abstraction's, or an instance
            that mentions no agent.
    """
    file = spec.file
    owner: dict[str, AgentId] = {}
    domains = {}
    for i in all_agents(abstraction):
        for n, d in abstraction.state_variables(i):
            owner[n] = i
            domains[n] = d
    if spec.assumptions():
        a = spec.assumptions()[0]
        raise ShieldError(
            f"assumption {a.name}: a shield spec has guarantees only (remove the assumption; "
            "the shield assumes nothing of the agents)",
            file=file,
            line=a.pos.line,
            column=a.pos.col,
        )
    obligations: list[Obligation] = []
    shared: list[SymbolicContext] = []

    def scratch() -> SymbolicContext:
        # one small manager for every care set and implication check of the spec (a fresh
        # default manager per instance cost more than the checks themselves)
        if not shared:
            shared.append(SymbolicContext(bdd=new_manager(memory_estimate=64 << 20)))
        return shared[0]

    for g in spec.guarantees():
        try:
            check_safety(g.formula, file=file)
        except MbdsError as e:
            raise ShieldError(
                f"guarantee {g.name} is not a safety property: {e.message}",
                file=e.file or file,
                line=e.line if e.line is not None else g.pos.line,
                column=e.column if e.line is not None else g.pos.col,
                hint=e.hint,
            ) from None
        seen: dict[Group, int] = {}
        for inst in _merged_invariants(instances(g.formula), owner):
            names = variables_of(inst)
            for atom in atoms(inst):
                for n in sorted(variables_of(atom)):
                    p = _position(atom, g.pos)
                    if n not in owner:
                        known = ", ".join(sorted(owner, key=lambda v: (len(v), v))[:6])
                        raise ShieldError(
                            f"guarantee {g.name}: {n} is not a state variable of the "
                            f"abstraction (its variables: {known}, ...); a shield spec "
                            "talks about the agents' states",
                            file=file,
                            line=p.line,
                            column=p.col,
                        )
                    sv = spec.variables.get(n)
                    if sv is not None and sv.domain != domains[n]:
                        raise ShieldError(
                            f"guarantee {g.name}: {n} has domain {_dom(sv.domain)} in the spec "
                            f"but {_dom(domains[n])} in the abstraction (adjust the spec's "
                            "parameters to the map and the number of agents)",
                            file=file,
                            line=sv.pos.line,
                            column=sv.pos.col,
                        )
            agents = tuple(sorted({owner[n] for n in names}))
            inst_atoms = atoms(inst)
            aut = translate(inst, care=care_set(inst_atoms, domains, context=scratch()))
            if not agents and aut.sink is None:
                continue  # a constant true instance
            if not agents:
                p = _position(inst, g.pos)
                raise ShieldError(
                    f"guarantee {g.name}: an instance mentions no agent's variable and is "
                    "false (a spec no shield can keep)",
                    file=file,
                    line=p.line,
                    column=p.col,
                )
            k = seen.get(agents, 0)
            seen[agents] = k + 1
            name = f"{g.name}[{','.join(map(str, agents))}]" + (f"#{k + 1}" if k else "")
            shape = gr1_kind(inst)
            kind: ObligationKind = {"invariant": "invariant", "transition": "step"}.get(
                shape or "", "monitor"
            )  # type: ignore[assignment]
            variables = tuple(sorted(names))
            implied = (
                builtin and kind == "invariant" and _implied(abstraction, agents, inst, scratch())
            )
            obligations.append(
                Obligation(
                    index=len(obligations),
                    name=name,
                    guarantee=g.name,
                    formula=inst,
                    agents=agents,
                    kind=kind,
                    automaton=aut,
                    implied=implied,
                    relative=_relative(inst_atoms),
                    pos=g.pos,
                    file=file,
                    variables=variables,
                )
            )
    return CompiledSpec(file, obligations)


def _dom(d: object) -> str:
    lo, hi = getattr(d, "lo", None), getattr(d, "hi", None)
    return f"{lo}..{hi}" if lo is not None else str(d)


def _implied(
    abstraction: FiniteAbstraction, agents: Group, inst: Formula, ctx: SymbolicContext
) -> bool:
    """Whether the abstraction's safety predicate on ``agents`` implies the invariant."""
    assert isinstance(inst, UnOp)
    try:
        abstraction.declare(ctx, agents)
        names = [n for i in agents for n, _ in abstraction.state_variables(i)]
        safe = abstraction.safe_states(ctx, agents) & ctx.invariant(names)
        return (safe & ~ctx.compile(inst.arg)) == ctx.bdd.false
    except MbdsError:
        return False


class ObligationTracker:
    """The explicit automaton states of a set of obligations along a trace.

    Args:
        obligations: the obligations to track.
        abstraction: the abstraction whose states are read (``valuation``).

    Attributes:
        memory: the automaton state of every tracked obligation after the last state read.
    """

    def __init__(self, obligations: Sequence[Obligation], abstraction: FiniteAbstraction) -> None:
        self.obligations = list(obligations)
        self.abstraction = abstraction
        self.memory: Memory = ()

    def reset(self, state: State) -> Memory:
        """Read the first state of a trace."""
        val = self.abstraction.valuation(tuple(state))
        self.memory = tuple(o.start(val) for o in self.obligations)
        return self.memory

    def advance(self, state: State) -> Memory:
        """Read the next state."""
        val = self.abstraction.valuation(tuple(state))
        self.memory = tuple(
            o.step(q, val) for o, q in zip(self.obligations, self.memory, strict=True)
        )
        return self.memory

    def violations(self, memory: Memory | None = None) -> list[str]:
        """The names of the obligations whose automaton is in its sink."""
        mem = self.memory if memory is None else memory
        return [o.name for o, q in zip(self.obligations, mem, strict=True) if o.violated(q)]

"""GR(1) games from spec files (``.ltl``): the GR(1) + safety-automata reduction.

:func:`spec_game` turns a parsed :class:`~mbds_formal.ltl.spec.Spec` into a
:class:`~mbds_formal.games.arena.GR1Game`. ``input`` variables belong to the
environment, ``output`` variables to the system, with their finite domains (the
arena enforces the domain invariants, as for every game). Every ``assume`` and
``guarantee`` is split into *instances*: its top-level conjuncts, with ``G``
distributed over ``&`` (``G(a & b)`` gives ``G a`` and ``G b``). Each instance
then goes where its GR(1) shape (:func:`mbds_formal.ltl.classify.gr1_kind`) says:

==================  ==================================  ==================================
instance            guarantee                           assumption
==================  ==================================  ==================================
``p`` (state)       ``sys_init``                        ``env_init`` (inputs only)
``G p``             ``sys_init p``, ``sys_trans p'``    ``env_init p``, ``env_trans p'``;
                                                        with outputs in ``p``: ``env_trans
                                                        p`` (checked one step late)
``G φ(s, X s)``     ``sys_trans φ``                     ``env_trans φ`` (no ``X`` output)
``G F p``           ``sys_justice p``                   ``env_justice p``
other safety        a monitor owned by the system       a monitor owned by the environment
==================  ==================================  ==================================

A *monitor* is the instance's minimal safety automaton
(:func:`mbds_formal.automata.translate.translate`, the translation the shields use,
under the domains' care set), whose state becomes a finite-domain variable
``_m{n}_{name}``. The automaton reads every state of the play, starting with the
first. A guarantee's monitor is updated by the system's move: ``q' = δ(q, s')``
is part of ``sys_trans`` and the sink is forbidden (``sys_init`` reads the first
state), so the system must keep the formula on the very step it answers. The
environment does not see the system's next outputs, so an assumption's monitor
runs one step behind: ``r`` is the automaton state after the states before the
current one, ``env_trans`` holds ``r' = δ(r, s) & r' != sink``; an environment
that has broken the assumption has no legal move on its next turn (and loses).
With ``--moore`` the system commits to its outputs before it sees the inputs, so
its monitors run one step behind too (a violation is caught on its next move).

Refused, with ``file:line:col`` of the offending sub-formula and the nearest GR(1)
form: liveness outside ``G F p`` (``F p``, ``G(p -> F q)``, ``U``, ``GF`` of a
temporal formula), an assumption that constrains outputs only or the next value of
an output, and atoms over undeclared variables.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from mbds_formal.automata.dfa import SafetyAutomaton, substitute_guard
from mbds_formal.automata.translate import Backend, translate
from mbds_formal.errors import GameError, MbdsError, NotSafetyError, SpecError
from mbds_formal.fileio import read_text
from mbds_formal.games.arena import GR1Game, InitMode
from mbds_formal.ltl.ast import (
    AP,
    BinOp,
    Bounded,
    Formula,
    IntRange,
    Pos,
    UnOp,
    atoms,
    subformulas,
    variables_of,
)
from mbds_formal.ltl.classify import check_safety, conjuncts, gr1_kind, nnf
from mbds_formal.ltl.printer import to_string
from mbds_formal.ltl.spec import Spec, SpecFormula, parse_spec
from mbds_formal.symbolic.backend import BackendName, BDDNode, conjoin, new_manager
from mbds_formal.symbolic.care import care_set
from mbds_formal.symbolic.context import SymbolicContext

__all__ = [
    "SpecGame",
    "Monitor",
    "Piece",
    "load_spec_game",
    "spec_game",
    "split_instances",
    "source_line",
    "monitor_relation",
]

Role = Literal["init", "invariant", "transition", "justice", "monitor"]


@dataclass(frozen=True)
class Monitor:
    """The automaton of one safety instance carried as a game variable ``var``."""

    var: str
    owner: Literal["env", "sys"]
    formula: Formula
    automaton: SafetyAutomaton
    source: SpecFormula


@dataclass(frozen=True)
class Piece:
    """One instance of a spec formula and the part of the arena it became."""

    source: SpecFormula
    formula: Formula
    role: Role


@dataclass
class SpecGame:
    """The arena of a spec, with what every spec formula contributed to it.

    Attributes:
        spec: the parsed spec.
        game: the arena.
        guarantees: the guarantees the arena carries (all of them unless a subset was
            asked for), in file order.
        pieces: every instance and its role.
        monitors: the monitors, in order of their variables.
        lines: the spec file's text by line (for ``file:line: text``).
    """

    spec: Spec
    game: GR1Game
    guarantees: list[SpecFormula]
    pieces: list[Piece] = field(default_factory=list)
    monitors: list[Monitor] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)

    def where(self, f: SpecFormula) -> str:
        """``file:line: text`` of a spec formula (its first source line)."""
        return source_line(self.spec.file, self.lines, f.pos)


def source_line(file: str, lines: Sequence[str], pos: Pos) -> str:
    """``file:line: text`` of the line at ``pos``."""
    text = lines[pos.line - 1].strip() if 0 < pos.line <= len(lines) else ""
    return f"{file}:{pos.line}: {text}"


def split_instances(f: Formula) -> list[Formula]:
    """The instances of a spec formula: top-level conjuncts, ``G`` pushed through ``&``."""
    out: list[Formula] = []
    for c in conjuncts(f):
        if isinstance(c, UnOp) and c.op == "G" and isinstance(c.arg, BinOp) and c.arg.op == "&":
            out += split_instances(
                BinOp("&", UnOp("G", c.arg.lhs, c.pos), UnOp("G", c.arg.rhs, c.pos), c.pos)
            )
        else:
            out.append(c)
    return out


def monitor_relation(
    ctx: SymbolicContext, var: str, aut: SafetyAutomaton, letters: Mapping[str, BDDNode]
) -> BDDNode:
    """``var' = δ(var, letter)``: the transition relation of automaton ``aut`` whose state is
    the finite-domain variable ``var`` (values ``0 .. num_states - 1``) of ``ctx``, its
    atom variables replaced by the BDDs ``letters`` (what the automaton reads)."""
    bdd = ctx.bdd
    memo: dict = {}
    rel = bdd.false
    for q, edges in enumerate(aut.edges):
        here = ctx.eq(var, q)
        for guard, dst in edges:
            rel |= (
                here & substitute_guard(guard, bdd, letters, memo) & ctx.eq(var, dst, primed=True)
            )
    return rel


def load_spec_game(
    path: str | Path,
    backend: BackendName | None = None,
    *,
    moore: bool = False,
    init: InitMode = "forall_exists",
    translator: Backend = "builtin",
) -> SpecGame:
    """Read a spec file and build its arena (see :func:`spec_game`).

    Raises:
        SpecError: the file is malformed, or a formula is outside GR(1) + safety
            (``file:line:col``).
    """
    text = read_text(path, "a spec file", SpecError)
    spec = parse_spec(text, str(path))
    return spec_game(
        spec, backend, moore=moore, init=init, translator=translator, lines=text.splitlines()
    )


def _err(msg: str, spec: Spec, node: object, fallback: Pos, hint: str | None = None) -> SpecError:
    pos = getattr(node, "pos", None)
    pos = pos if isinstance(pos, Pos) else fallback
    return SpecError(msg, file=pos.file or spec.file, line=pos.line, column=pos.col, hint=hint)


def _check_variables(spec: Spec, sf: SpecFormula) -> None:
    for a in atoms(sf.formula):
        missing = sorted(variables_of(a) - set(spec.variables))
        if missing:
            known = ", ".join(spec.variables) or "none"
            raise _err(
                f"{sf.kind} {sf.name}: unknown variable {missing[0]} (declared: {known})",
                spec,
                a,
                sf.pos,
                hint=f"declare it with `input {missing[0]} : bool` or `output {missing[0]} : bool`",
            )


def _nearest_form(bad: Formula, inst: Formula) -> str:
    """The GR(1) form nearest to a formula outside GR(1) + safety."""
    if isinstance(inst, UnOp) and inst.op == "G":
        a = inst.arg
        if isinstance(a, UnOp) and a.op == "F":
            return (
                "a justice goal G F p needs a state formula p; move the temporal part into a "
                "guarantee of its own, or bound it: G F[0..k] p is a safety monitor"
            )
        if isinstance(a, BinOp) and a.op == "->" and isinstance(a.rhs, UnOp) and a.rhs.op == "F":
            p, q = to_string(a.lhs), to_string(a.rhs.arg)
            return (
                f"a response needs a bound to be a safety monitor: G({p} -> F[0..k] {q}); "
                f"or, as a justice goal, G F {q}"
            )
    if isinstance(bad, UnOp) and bad.op == "F":
        q = to_string(bad.arg)
        return f"write the justice goal G F {q}, or bound the eventuality: F[0..k] {q}"
    if isinstance(bad, BinOp) and bad.op == "U":
        return "use the weak until a W b (a safety monitor), with G F b if b must happen"
    return "GR(1) formulas are state formulas, G p, G of one-step formulas, G F p, or safety"


def _classify(spec: Spec, sf: SpecFormula, inst: Formula) -> Role:
    kind = gr1_kind(inst)
    if kind is not None:
        return kind
    try:
        check_safety(inst, file=spec.file)
    except NotSafetyError as e:
        bad = _first_liveness(inst)
        where = e.subformula
        raise SpecError(
            f"{sf.kind} {sf.name}: {to_string(inst)} is outside GR(1) + safety: its "
            f"sub-formula {where} is a liveness obligation that is not a justice goal G F p",
            file=e.file or spec.file,
            line=e.line if e.line is not None else sf.pos.line,
            column=e.column if e.line is not None else sf.pos.col,
            hint=_nearest_form(bad if bad is not None else inst, inst),
        ) from None
    return "monitor"


def _first_liveness(f: Formula) -> Formula | None:
    for g in subformulas(nnf(f)):
        if (isinstance(g, UnOp) and g.op == "F") or (isinstance(g, BinOp) and g.op in ("U", "M")):
            return g
    return None


def _has_next(f: Formula, names: set[str]) -> Formula | None:
    """The first ``X`` sub-formula (or primed name) that reads one of ``names`` next."""
    for g in subformulas(f):
        if (isinstance(g, UnOp) and g.op in ("X", "X[!]")) or (
            isinstance(g, Bounded) and g.op == "X" and g.hi >= 1
        ):
            if variables_of(g.arg) & names:
                return g
        if isinstance(g, AP) and g.name.endswith("'") and g.name[:-1] in names:
            return g
    return None


def _check_assumption(spec: Spec, sf: SpecFormula, inst: Formula, role: Role) -> None:
    outs = set(spec.outputs())
    names = variables_of(inst)
    hint = (
        "the environment chooses only the inputs; make it a guarantee, or let the "
        "assumption constrain inputs"
    )
    if names and names <= outs:
        raise _err(
            f"assume {sf.name}: {to_string(inst)} is an assumption over outputs only "
            f"({', '.join(sorted(names))}), which the environment does not choose",
            spec,
            inst,
            sf.pos,
            hint=hint,
        )
    if role == "init" and names & outs:
        raise _err(
            f"assume {sf.name}: an initial assumption over the output "
            f"{sorted(names & outs)[0]}, which the environment does not choose",
            spec,
            inst,
            sf.pos,
            hint=hint,
        )
    if role == "transition":
        bad = _has_next(inst, outs)
        if bad is not None:
            out = sorted(variables_of(bad) & outs)[0]
            raise _err(
                f"assume {sf.name}: the assumption constrains the next value of the output "
                f"{out}, which the environment does not choose",
                spec,
                bad,
                sf.pos,
                hint=hint,
            )


def spec_game(
    spec: Spec,
    backend: BackendName | None = None,
    *,
    moore: bool = False,
    init: InitMode = "forall_exists",
    translator: Backend = "builtin",
    keep: Collection[int] | None = None,
    lines: Sequence[str] | None = None,
) -> SpecGame:
    """The GR(1) arena of a spec (module docstring).

    Args:
        spec: a parsed spec.
        backend: the BDD backend.
        moore: Moore semantics (default Mealy, as slugs).
        init: initial-state quantification of the arena.
        translator: the safety-automaton translator of the monitors.
        keep: indices into ``spec.guarantees()`` of the guarantees to carry (all by
            default; assumptions are always kept), for unrealizable cores.
        lines: the spec's text by line (read from ``spec.file`` when not given).

    Raises:
        SpecError: a formula outside GR(1) + safety, an assumption over outputs, an
            unknown variable (``file:line:col``).
    """
    if lines is None:
        try:
            lines = read_text(spec.file, "a spec file", SpecError).splitlines()
        except (OSError, MbdsError):
            lines = []
    guarantees = spec.guarantees()
    chosen = [g for i, g in enumerate(guarantees) if keep is None or i in set(keep)]
    if not spec.variables:
        raise SpecError(
            "not a game: the spec declares no input or output variable",
            file=spec.file,
            hint="declare the environment's variables with `input` and the system's with `output`",
        )
    pieces: list[Piece] = []
    for sf in [*spec.assumptions(), *chosen]:
        _check_variables(spec, sf)
        for inst in split_instances(sf.formula):
            role = _classify(spec, sf, inst)
            if sf.kind == "assume":
                _check_assumption(spec, sf, inst, role)
            pieces.append(Piece(sf, inst, role))

    ctx = SymbolicContext(backend)
    env = [n for n, v in spec.variables.items() if v.owner == "input"]
    sys_ = [n for n, v in spec.variables.items() if v.owner == "output"]
    for n, v in spec.variables.items():
        ctx.declare(n, v.domain, "env" if v.owner == "input" else "sys")
    bdd = ctx.bdd
    outs = set(sys_)
    parts: dict[str, list[BDDNode]] = {
        k: [] for k in ("env_init", "sys_init", "env_trans", "sys_trans", "env_j", "sys_j")
    }
    goal_names: list[str] = []
    monitors: list[Monitor] = []
    scratch = SymbolicContext(bdd=new_manager(memory_estimate=32 << 20))
    domains = spec.domains()

    def compile_(f: Formula, where: Piece, *, primed: bool = False) -> BDDNode:
        try:
            return ctx.compile(f, primed=primed)
        except GameError as e:
            raise _err(
                f"{where.source.kind} {where.source.name}: {e.message}", spec, f, where.source.pos
            ) from None

    for piece in pieces:
        sf, f, role = piece.source, piece.formula, piece.role
        guar = sf.kind == "guarantee"
        who: Literal["env", "sys"] = "sys" if guar else "env"
        if role == "init":
            parts[f"{who}_init"].append(compile_(f, piece))
        elif role == "invariant":
            assert isinstance(f, UnOp)
            if guar or not (variables_of(f) & outs):
                parts[f"{who}_init"].append(compile_(f.arg, piece))
                parts[f"{who}_trans"].append(compile_(f.arg, piece, primed=True))
            else:  # over outputs too: the environment is held to it one step late
                parts["env_trans"].append(compile_(f.arg, piece))
        elif role == "transition":
            assert isinstance(f, UnOp)
            parts[f"{who}_trans"].append(compile_(f.arg, piece))
        elif role == "justice":
            assert isinstance(f, UnOp) and isinstance(f.arg, UnOp)
            parts[f"{who}_j"].append(compile_(f.arg.arg, piece))
            if guar:
                goal_names.append(source_line(spec.file, lines, sf.pos))
        else:
            inst_atoms = atoms(f)
            aut = translate(
                f, backend=translator, care=care_set(inst_atoms, domains, context=scratch)
            )
            if aut.sink is None:
                continue  # never violated: nothing to carry
            var = f"_m{len(monitors)}_{sf.name}"
            if var in ctx.vars:
                raise SpecError(
                    f"monitor variable {var} clashes with a declared variable", file=spec.file
                )
            ctx.declare(var, IntRange(0, aut.num_states - 1), who)
            # the guarantee's monitor reads the next state; the assumption's the current one,
            # and so does a Moore system's (it commits to its outputs before the inputs)
            ahead = guar and not moore
            letters = {aut.var_of[a]: compile_(a, piece, primed=ahead) for a in inst_atoms}
            step = monitor_relation(ctx, var, aut, letters)
            ok_next = ~ctx.eq(var, aut.sink, primed=True)
            if ahead:
                first = {aut.var_of[a]: compile_(a, piece) for a in inst_atoms}
                start = bdd.false
                for guard, dst in aut.edges[aut.initial]:
                    start |= substitute_guard(guard, bdd, first, {}) & ctx.eq(var, dst)
                parts["sys_init"].append(start & ~ctx.eq(var, aut.sink))
                parts["sys_trans"] += [step, ok_next]
            else:
                parts[f"{who}_init"].append(ctx.eq(var, aut.initial))
                parts[f"{who}_trans"] += [step, ok_next]
            (env if not guar else sys_).append(var)
            monitors.append(Monitor(var, who, f, aut, sf))
    try:
        game = GR1Game(
            ctx,
            env,
            sys_,
            env_init=conjoin(bdd, parts["env_init"]),
            sys_init=conjoin(bdd, parts["sys_init"]),
            env_trans=[u for u in parts["env_trans"] if u != bdd.true],
            sys_trans=[u for u in parts["sys_trans"] if u != bdd.true],
            env_justice=parts["env_j"],
            sys_justice=parts["sys_j"],
            moore=moore,
            init=init,
            goal_names=goal_names,
        )
    except GameError as e:
        raise SpecError(e.message, file=spec.file) from None
    return SpecGame(spec, game, chosen, pieces, monitors, list(lines))

"""The slugs input format ``.slugsin``: reader and writer.

A file has sections ``[INPUT] [OUTPUT] [ENV_INIT] [SYS_INIT] [ENV_TRANS]
[SYS_TRANS] [ENV_LIVENESS] [SYS_LIVENESS]``; ``#`` starts a comment line. Input
and output sections list one boolean variable per line; the other sections hold
one formula per line (the lines of a section are conjoined, liveness lines are
separate goals; as in slugs, a liveness line may mention next values, inputs and
outputs alike, and then holds on the transitions it is true of). Formulas are in
prefix notation: ``! f``, ``& f g``, ``| f g``,
``^ f g``, constants ``0 1``, variables with ``'`` for the next value, and
memory buffers ``$ N f_0 ... f_{N-1}`` whose value is ``f_{N-1}``, inside
which ``? i`` refers back to ``f_i`` of the innermost enclosing buffer.

Variables are declared in file order with current and next copy interleaved,
the order slugs uses.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from mbds_formal.errors import FormatError
from mbds_formal.fileio import read_text
from mbds_formal.games.arena import GR1Game, InitMode
from mbds_formal.ltl.ast import BoolDomain
from mbds_formal.symbolic.backend import BackendName, BDDNode, conjoin, drops_frames_on_error
from mbds_formal.symbolic.context import SymbolicContext

__all__ = ["read_slugsin", "parse_slugsin", "write_slugsin", "bdd_to_slugs"]

SECTIONS = (
    "[INPUT]",
    "[OUTPUT]",
    "[ENV_INIT]",
    "[SYS_INIT]",
    "[ENV_TRANS]",
    "[SYS_TRANS]",
    "[ENV_LIVENESS]",
    "[SYS_LIVENESS]",
)

PLUGIN_SECTIONS = {
    "[OUTPUT_F]": "--IROSfastslow",
    "[OUTPUT_S]": "--IROSfastslow",
    "[OUTPUT_A]": "--analyzeInterleaving",
    "[OUTPUT_B]": "--analyzeInterleaving",
    "[OBSERVABLE_INPUT]": "--computeIncompleteInformationEstimator",
    "[UNOBSERVABLE_INPUT]": "--computeIncompleteInformationEstimator",
    "[CONTROLLABLE_INPUT]": "--computeIncompleteInformationEstimator",
    "[MOTION STATE OUTPUT]": "--nonDeterministicMotion",
    "[MOTION CONTROLLER OUTPUT]": "--nonDeterministicMotion",
    "[OTHER OUTPUT]": "--nonDeterministicMotion",
    "[ABSTRACTION_REGION_BDDS]": "--nonDeterministicMotion",
}
"""Sections that only a slugs plugin reads (the option that selects it): refused by name."""


def unknown_section_message(header: str) -> str:
    """The message for a section header that is not one of :data:`SECTIONS`."""
    plugin = PLUGIN_SECTIONS.get(header)
    if plugin is not None:
        return (
            f"section {header} belongs to the slugs plugin {plugin}, whose game is not plain "
            "GR(1); only the sections " + " ".join(SECTIONS) + " are supported"
        )
    return f"unknown section {header} (the sections are {' '.join(SECTIONS)})"


def read_slugsin(
    path: str | Path,
    backend: BackendName | None = None,
    *,
    ctx: SymbolicContext | None = None,
    init: InitMode = "forall_exists",
    moore: bool = False,
    reorder: bool = True,
) -> GR1Game:
    """Read a ``.slugsin`` file into a :class:`GR1Game` (Mealy, slugs' initial semantics).

    With ``reorder`` (the default) dynamic variable reordering is on while the
    formulas are built (some lines of the AMBA encodings blow up under the file
    order otherwise) and restored to its previous setting afterwards.

    Raises:
        FormatError: malformed input, with ``file:line:col``.
        OSError: the file cannot be read.
    """
    path = Path(path)
    text = read_text(path, "a .slugsin game file")
    return parse_slugsin(
        text, backend, filename=str(path), ctx=ctx, init=init, moore=moore, reorder=reorder
    )


def _tokens(line: str) -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    i, n = 0, len(line)
    while i < n:
        if line[i].isspace():
            i += 1
            continue
        j = i
        while j < n and not line[j].isspace():
            j += 1
        out.append((line[i:j], i + 1))
        i = j
    return out


@drops_frames_on_error
def parse_slugsin(
    text: str,
    backend: BackendName | None = None,
    *,
    filename: str = "<slugsin>",
    ctx: SymbolicContext | None = None,
    init: InitMode = "forall_exists",
    moore: bool = False,
    reorder: bool = True,
) -> GR1Game:
    """Parse ``.slugsin`` text; see :func:`read_slugsin`."""
    section: str | None = None
    inputs: list[str] = []
    outputs: list[str] = []
    lines: dict[str, list[tuple[int, str]]] = {s: [] for s in SECTIONS[2:]}
    seen: set[str] = set()
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        col = raw.index(line[0]) + 1
        if line.startswith("["):
            if line not in SECTIONS:
                raise FormatError(
                    unknown_section_message(line),
                    file=filename,
                    line=lineno,
                    column=col,
                    source=raw,
                )
            section = line
            continue
        if section is None:
            raise FormatError(
                "text before the first section header",
                file=filename,
                line=lineno,
                column=col,
                source=raw,
            )
        if section in ("[INPUT]", "[OUTPUT]"):
            name = line
            if any(c.isspace() for c in name) or name.endswith("'") or name in "!&|^$?01":
                raise FormatError(
                    f"invalid variable name {name!r}",
                    file=filename,
                    line=lineno,
                    column=col,
                    source=raw,
                )
            if name in seen:
                raise FormatError(
                    f"variable {name} declared twice",
                    file=filename,
                    line=lineno,
                    column=col,
                    source=raw,
                )
            seen.add(name)
            (inputs if section == "[INPUT]" else outputs).append(name)
        else:
            lines[section].append((lineno, raw))
    if not inputs and not outputs:
        raise FormatError(empty_game_message(lines), file=filename)
    ctx = ctx if ctx is not None else SymbolicContext(backend)
    for n in inputs:
        ctx.declare(n, BoolDomain(), "env")
    for n in outputs:
        ctx.declare(n, BoolDomain(), "sys")
    ins, outs = set(inputs), set(outputs)
    old = ctx.bdd.configure(reordering=True)["reordering"] if reorder else None
    try:
        return _build(ctx, filename, inputs, outputs, ins, outs, lines, init, moore)
    finally:
        if old is not None:
            ctx.bdd.configure(reordering=old)


def empty_game_message(lines: dict[str, list]) -> str:
    """The message for a game without variables, saying what the file held."""
    read = [f"{len(v)} line(s) in {k}" for k, v in lines.items() if v]
    what = "only " + ", ".join(read) if read else "nothing: the file is empty or only comments"
    return (
        f"not a game: no [INPUT] or [OUTPUT] variable is declared (read {what}); "
        "the game would be trivially realizable"
    )


def _build(ctx, filename, inputs, outputs, ins, outs, lines, init, moore) -> GR1Game:  # noqa: ANN001
    allowed = {
        "[ENV_INIT]": (ins | outs, False),
        "[SYS_INIT]": (ins | outs, False),
        "[ENV_TRANS]": (ins | outs, ins),
        "[SYS_TRANS]": (ins | outs, ins | outs),
        "[ENV_LIVENESS]": (ins | outs, ins | outs),
        "[SYS_LIVENESS]": (ins | outs, ins | outs),
    }
    bdd = ctx.bdd

    parsed: dict[str, list[BDDNode]] = {}
    for sec, items in lines.items():
        cur_ok, next_ok = allowed[sec]
        parsed[sec] = []
        for lineno, raw in items:
            parts = _parse_formula(ctx, raw, lineno, filename, sec, cur_ok, next_ok or set())
            if "LIVENESS" in sec:  # one goal per line
                parsed[sec].append(conjoin(bdd, parts))
            else:
                parsed[sec].extend(parts)

    names = [source_name(filename, n, raw) for n, raw in lines["[SYS_LIVENESS]"]]
    return game_from_sections(
        ctx, inputs, outputs, parsed, moore=moore, init=init, goal_names=names
    )


def source_name(filename: str, lineno: int, raw: str, width: int = 60) -> str:
    """``file:line: text`` of a source line, the text cut to ``width`` characters."""
    text = raw.strip()
    if len(text) > width:
        text = text[: width - 1] + "…"
    return f"{filename}:{lineno}: {text}"


def game_from_sections(
    ctx: SymbolicContext,
    inputs: list[str],
    outputs: list[str],
    sections: dict[str, list[BDDNode]],
    *,
    moore: bool,
    init: InitMode,
    goal_names: list[str] | None = None,
) -> GR1Game:
    """The game of slugs-style sections: init lines conjoined, trans lines kept as parts."""
    bdd = ctx.bdd

    return GR1Game(
        ctx,
        inputs,
        outputs,
        env_init=conjoin(bdd, sections["[ENV_INIT]"]),
        sys_init=conjoin(bdd, sections["[SYS_INIT]"]),
        env_trans=sections["[ENV_TRANS]"],
        sys_trans=sections["[SYS_TRANS]"],
        env_justice=sections["[ENV_LIVENESS]"],
        sys_justice=sections["[SYS_LIVENESS]"],
        moore=moore,
        init=init,
        goal_names=list(goal_names or []),
    )


def _parse_formula(
    ctx: SymbolicContext,
    raw: str,
    lineno: int,
    filename: str,
    section: str,
    cur_ok: set[str],
    next_ok: set[str],
) -> list[BDDNode]:
    """Evaluate one prefix formula line to its top-level conjuncts (iteratively: lines nest
    thousands deep; the conjuncts are kept apart as parts of a partitioned relation)."""
    bdd = ctx.bdd
    toks = _tokens(raw)

    def err(msg: str, col: int) -> FormatError:
        return FormatError(msg, file=filename, line=lineno, column=col, source=raw)

    # Frames: ["op", symbol, arity, args, col] or ["mem", size, memory, col]
    stack: list[list] = []
    result: BDDNode | _Conj | None = None
    k = 0
    n = len(toks)
    while k < n:
        tok, col = toks[k]
        k += 1
        value: BDDNode | _Conj | None = None
        if tok == "&" and all(f[0] == "op" and f[1] == "&&" for f in stack):
            # a top-level conjunction: keep the conjuncts apart (partition parts)
            stack.append(["op", "&&", 2, [], col])
        elif tok in ("&", "|", "^"):
            stack.append(["op", tok, 2, [], col])
        elif tok == "!":
            stack.append(["op", tok, 1, [], col])
        elif tok == "$":
            if k >= n:
                raise err("'$' needs a buffer size", col)
            size_tok, scol = toks[k]
            k += 1
            if not size_tok.isdigit() or int(size_tok) < 1:
                raise err(f"buffer size must be a positive integer, not {size_tok!r}", scol)
            stack.append(["mem", int(size_tok), [], col])
        elif tok == "?":
            if k >= n:
                raise err("'?' needs a buffer index", col)
            idx_tok, icol = toks[k]
            k += 1
            mem = next((f for f in reversed(stack) if f[0] == "mem"), None)
            if mem is None:
                raise err("'?' outside a '$' memory buffer", col)
            if not idx_tok.isdigit() or int(idx_tok) >= len(mem[2]):
                raise err(
                    f"back-reference ? {idx_tok} to an entry not yet defined "
                    f"(the buffer holds {len(mem[2])})",
                    icol,
                )
            value = mem[2][int(idx_tok)]
        elif tok == "0":
            value = bdd.false
        elif tok == "1":
            value = bdd.true
        else:
            primed = tok.endswith("'")
            name = tok[:-1] if primed else tok
            if name not in ctx.vars:
                raise err(f"unknown variable {tok}", col)
            if name not in (next_ok if primed else cur_ok):
                where = "next value" if primed else "value"
                raise err(f"the {where} of {name} may not appear in {section}", col)
            v = ctx.vars[name]
            value = bdd.var(v.pbits[0] if primed else v.bits[0])
        # deliver completed values upwards
        while value is not None:
            if not stack:
                if result is not None or k < n:
                    # a complete formula followed by more tokens
                    raise err(f"stray token {toks[k][0]!r} after a complete formula", toks[k][1])
                result = value
                value = None
                break
            top = stack[-1]
            if top[0] == "op":
                top[3].append(value)
                if len(top[3]) < top[2]:
                    value = None
                    break
                stack.pop()
                args = top[3]
                if top[1] == "!":
                    value = ~args[0]
                elif top[1] == "&":
                    value = args[0] & args[1]
                elif top[1] == "&&":
                    value = _Conj(
                        [w for a in args for w in (a.parts if isinstance(a, _Conj) else [a])]
                    )
                elif top[1] == "|":
                    value = args[0] | args[1]
                else:
                    value = bdd.apply("xor", args[0], args[1])
            else:
                top[2].append(value)
                if len(top[2]) < top[1]:
                    value = None
                    break
                stack.pop()
                value = top[2][-1]
    if stack or result is None:
        col = len(raw.rstrip()) + 1
        raise err("premature end of formula", col)
    if isinstance(result, _Conj):
        return [u for u in result.parts if u != bdd.true] or [bdd.true]
    return [result]


class _Conj:
    """The conjuncts of a top-level ``&`` chain, kept apart."""

    __slots__ = ("parts",)

    def __init__(self, parts: list) -> None:
        self.parts = parts


# ---------------------------------------------------------------- writer


def bdd_to_slugs(ctx: SymbolicContext, u: BDDNode, *, rename: dict[str, str] | None = None) -> str:
    """A prefix formula for ``u``: one memory buffer entry per BDD node (linear in the BDD)."""
    bdd = ctx.bdd
    if u == bdd.true:
        return "1"
    if u == bdd.false:
        return "0"
    rename = rename or {}
    index: dict[BDDNode, int] = {}
    entries: list[str] = []

    def ref(w: BDDNode) -> str:
        if w == bdd.true:
            return "1"
        if w == bdd.false:
            return "0"
        return f"? {index[w]}"

    # iterative post-order over the (complement-free view of the) DAG
    stack: list[tuple[BDDNode, bool]] = [(u, False)]
    while stack:
        w, done = stack.pop()
        if w in index or w == bdd.true or w == bdd.false:
            continue
        v = w.var
        lo, hi = bdd.let({v: False}, w), bdd.let({v: True}, w)
        if not done:
            stack.append((w, True))
            stack.append((hi, False))
            stack.append((lo, False))
            continue
        name = rename.get(v, v)
        entries.append(f"| & {name} {ref(hi)} & ! {name} {ref(lo)}")
        index[w] = len(entries) - 1
    if len(entries) == 1:
        return entries[0]
    return f"$ {len(entries)} " + " ".join(entries)


def write_slugsin(game: GR1Game) -> str:
    """The game as ``.slugsin`` text (finite-domain variables appear as their bits)."""
    ctx = game.ctx
    out: list[str] = []
    names: dict[str, str] = {}

    def lines(us: Iterable[BDDNode]) -> list[str]:
        return [bdd_to_slugs(ctx, u, rename=names) for u in us]

    out.append("[INPUT]")
    out += ctx.bits(game.env_vars)
    out.append("")
    out.append("[OUTPUT]")
    out += ctx.bits(game.sys_vars)
    inv_e, inv_s = ctx.invariant(game.env_vars), ctx.invariant(game.sys_vars)
    sections = [
        ("[ENV_INIT]", [game.env_init & inv_e]),
        ("[SYS_INIT]", [game.sys_init & inv_s]),
        ("[ENV_TRANS]", [*game.env_trans, ctx.invariant(game.env_vars, primed=True)]),
        ("[SYS_TRANS]", [*game.sys_trans, ctx.invariant(game.sys_vars, primed=True)]),
        ("[ENV_LIVENESS]", list(game.env_justice)),
        ("[SYS_LIVENESS]", list(game.sys_justice)),
    ]
    for head, us in sections:
        us = [u for u in us if u != ctx.bdd.true] or ([] if "LIVENESS" in head else [ctx.bdd.true])
        out.append("")
        out.append(head)
        out += lines(us)
    return "\n".join(out) + "\n"

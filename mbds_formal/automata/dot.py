"""DOT (Graphviz) output of safety automata.

States are circles numbered as in the automaton, the initial state has an
incoming arrow, the rejecting sink is a filled grey box labelled ``sink``, and
edges carry readable guards over atom labels (``a & !b | pos0 != pos1``; don't-
care letters outside the care set are used to shorten them).
"""

from __future__ import annotations

from .dfa import SafetyAutomaton, atom_label, guard_to_expr

__all__ = ["to_dot"]


def _esc(s: str) -> str:
    return s.replace("\\", "\\\\").replace('"', '\\"')


def to_dot(aut: SafetyAutomaton, *, name: str | None = None, show_sink: bool = True) -> str:
    """The automaton as a DOT digraph.

    Args:
        name: a graph label (default: :attr:`SafetyAutomaton.name`).
        show_sink: draw the sink and the edges into it (else a violation is a missing edge).
    """
    mgr = aut.manager
    names = {v: atom_label(x) for x, v in aut.var_of.items()}
    order = {v: i for i, v in enumerate(aut.var_names)}
    title = aut.name if name is None else name
    lines = [
        "digraph safety_automaton {",
        "  rankdir=LR;",
        '  node [shape=circle, fontname="Helvetica"];',
    ]
    lines.append('  edge [fontname="Helvetica"];')
    if title:
        lines.append(f'  label="{_esc(title)}"; labelloc=t;')
    lines.append('  __init [shape=none, label="", width=0, height=0];')
    for s in aut.states:
        if s == aut.sink:
            if show_sink:
                lines.append(f'  {s} [shape=box, style=filled, fillcolor=lightgrey, label="sink"];')
        else:
            lines.append(f'  {s} [label="{s}"];')
    lines.append(f"  __init -> {aut.initial};")
    for s in aut.states:
        if s == aut.sink and not show_sink:
            continue
        for g, d in aut.edges[s]:
            if d == aut.sink and not show_sink:
                continue
            label = guard_to_expr(
                mgr,
                g,
                names,
                care=aut.care,
                and_=" & ",
                not_="!",
                true="true",
                false="false",
                order=order,
            )
            lines.append(f'  {s} -> {d} [label="{_esc(label)}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"

"""The code's import graph against ``docs/architecture.md``.

The stage table of the architecture page says, per folder, which stages it may
import ("depends on"). This test reads every module's imports (module level and
inside functions) with :mod:`ast`, and checks that

- every import between stages is one the table allows (the shared utilities
  ``errors``, ``fileio``, ``limits`` and ``_lazy`` are allowed everywhere);
- no two modules import each other, directly or through others, at module level
  (no import cycles);
- every stage folder in the code has a row in the table, and every row names a
  folder that exists.
"""

from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

from tests.conftest import REPO

PACKAGE = REPO / "mbds_formal"
UTILITIES = {"errors", "fileio", "limits", "_lazy", "(root)"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(REPO).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(name: str, path: Path) -> list[tuple[str, bool]]:
    """(imported module, at module level) for every ``mbds_formal`` import of a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    top = set(map(id, tree.body))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets = [target]
            # ``from mbds_formal import limits`` imports the module mbds_formal.limits
            if target in ("mbds_formal",) or target.endswith((".envs", ".shields", ".marl")):
                targets = [f"{target}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        out += [(t, id(node) in top) for t in targets if t.startswith("mbds_formal")]
    return out


def _stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(root)"


def _documented() -> dict[str, set[str]]:
    """Stage -> the stages its row in docs/architecture.md lets it import."""
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    table: dict[str, set[str]] = {}
    for line in text.splitlines():
        m = re.match(r"\|\s*`mbds_formal/(\w+)/?`\s*\|.*\|\s*(.*?)\s*\|\s*$", line)
        if m:
            deps = m.group(2)
            allowed = set(re.findall(r"`(\w+)`", deps))
            if "everything" in deps:
                allowed = {"*"}
            table[m.group(1)] = allowed
    return table


def test_the_table_names_every_stage_folder():
    table = _documented()
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders - set(table) == set(), "stage folders without a row in docs/architecture.md"
    assert set(table) - folders - {"cli"} == set(), "rows for folders that do not exist"


def test_imports_between_stages_follow_the_table():
    table = _documented()
    table.setdefault("cli", {"*"})
    wrong = []
    for name, path in _modules().items():
        src = _stage(name)
        if src in UTILITIES:
            continue
        allowed = table.get(src, set())
        for target, _ in _imports(name, path):
            dst = _stage(target)
            if dst == src or dst in UTILITIES or "*" in allowed:
                continue
            if dst not in allowed:
                wrong.append(f"{name} imports {target} ({src} -> {dst})")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycles_at_module_level():
    mods = _modules()
    graph: dict[str, set[str]] = defaultdict(set)
    for name, path in mods.items():
        for target, top in _imports(name, path):
            if not top:
                continue
            # resolve to a module we have (``from pkg import name`` may name an attribute)
            while target not in mods and "." in target:
                target = target.rsplit(".", 1)[0]
            if target != name and target in mods:
                graph[name].add(target)
    # Tarjan's strongly connected components
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(mods):
        if v not in index:
            visit(v)
    assert not cycles, cycles

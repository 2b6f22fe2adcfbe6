"""The README's Python examples run and say what they claim."""

from __future__ import annotations

import re

from tests.conftest import REPO


def test_readme_python_blocks_run():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks
    for block in blocks:
        ns: dict[str, object] = {}
        exec(compile(block, "README.md", "exec"), ns)
        # the comment "# executed == X, replaced == Y" is a claim: check it
        for claim in re.findall(r"# (executed == .*)", block):
            lhs, rhs = claim.split(", replaced == ")
            assert ns["executed"] == eval(lhs.removeprefix("executed == "))
            assert ns["replaced"] == eval(rhs)

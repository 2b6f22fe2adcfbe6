"""Tokenizer of LTL formulas in Spot's syntax (see :mod:`mbds_formal.ltl.parser`).

Words follow Spot's lexer (``scantl.ll``); every token carries its line and
column so that parse errors can point at it.
"""

from __future__ import annotations

import re
from collections.abc import Collection
from dataclasses import dataclass

from mbds_formal.errors import SpecError
from mbds_formal.limits import MAX_INT

__all__ = ["Token", "tokenize", "IDENT_RE"]

IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*")
"""A plain identifier: letters, digits, ``_``, single inner dots."""

# Longest first: the tokenizer tries these in order.
_PUNCT = [
    "<-->", "<->", "<=>", "-->", "->", "=>", "<>", "<=", ">=", "==", "!=", ":=",
    "&&", "||", "/\\", "\\/", "[]", "..",
    "<", ">", "=", "!", "~", "&", "|", "^", "(", ")", "[", "]", "{", "}", ",", ":",
    "+", "-", "*",
]  # fmt: skip
_CANON = {
    "&&": "&", "/\\": "&", "||": "|", "\\/": "|", "^": "xor", "~": "!",
    "=>": "->", "-->": "->", "<=>": "<->", "<-->": "<->", "==": "=",
    "[]": "G", "<>": "F", "V": "R",
}  # fmt: skip
_SPOT_ONLY = {
    ";": "SERE concatenation ';'",
    "@": "'@'",
    "$": "'$' outside a range bound",
    "%": "'%'",
    "?": "'?'",
    "'": "a single quote (quote names with double quotes)",
    "`": "a backquote",
}
_WORD_RE = IDENT_RE
_NUM_RE = re.compile(r"[0-9]+")
_SPACE_RE = re.compile(r"[ \t\r\f\v]+")


@dataclass(frozen=True, slots=True)
class Token:
    """A token: ``kind`` is ``ident``, ``string``, ``num``, ``op`` or ``eof``.

    ``value`` is the canonical operator for ``op`` tokens (``&&`` gives ``&``),
    the name for ``ident``/``string``, the integer for ``num``.
    """

    kind: str
    value: object
    text: str
    line: int
    col: int

    def show(self) -> str:
        return "end of input" if self.kind == "eof" else repr(self.text)


class _Source:
    """Maps absolute (line, col) positions back to source text for error messages."""

    def __init__(
        self, file: str, lines: list[str], line_offset: int = 0, col_offset: int = 0
    ) -> None:
        self.file = file
        self.lines = lines
        self.line_offset = line_offset
        self.col_offset = col_offset

    def text(self, line: int) -> str | None:
        k = line - self.line_offset - 1
        if 0 <= k < len(self.lines):
            s = self.lines[k]
            return " " * self.col_offset + s if k == 0 and self.col_offset else s
        return None

    def error(self, message: str, line: int, col: int, hint: str | None = None) -> SpecError:
        return SpecError(
            message, file=self.file, line=line, column=col, source=self.text(line), hint=hint
        )


def tokenize(
    text: str,
    *,
    src: _Source,
    line_offset: int = 0,
    col_offset: int = 0,
    spot_words: bool = True,
    comments: bool = False,
    names: Collection[str] = frozenset(),
) -> list[Token]:
    """Split ``text`` into tokens with absolute 1-based positions.

    Args:
        spot_words: apply Spot's operator-letter splitting of words (``GFa``);
            off for declarations, where every word is a name.
        comments: ``#`` starts a comment to the end of the line (spec files).
        names: declared names, always read as one word (``GREEN`` is not ``G REEN``).
    """
    toks: list[Token] = []
    i, n = 0, len(text)
    line, line_start = 1, 0
    expect_operand = True
    brackets: list[str] = []  # 'bound' (after X/F/G) or 'index'

    def pos_of(k: int) -> tuple[int, int]:
        col = k - line_start + 1
        if line == 1:
            col += col_offset
        return line + line_offset, col

    def add(kind: str, value: object, txt: str, k: int) -> None:
        ln, col = pos_of(k)
        toks.append(Token(kind, value, txt, ln, col))

    while i < n:
        c = text[i]
        if c == "\n":
            i += 1
            line += 1
            line_start = i
            continue
        m = _SPACE_RE.match(text, i)
        if m:
            i = m.end()
            continue
        if comments and c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if text.startswith("/*", i):
            j = text.find("*/", i + 2)
            if j < 0:
                ln, col = pos_of(i)
                raise src.error("unclosed comment: '/*' is never closed by '*/'", ln, col)
            for k in range(i, j):
                if text[k] == "\n":
                    line += 1
                    line_start = k + 1
            i = j + 2
            continue
        if c == '"':
            j, buf = i + 1, []
            while j < n and text[j] != '"':
                if text[j] == "\\" and j + 1 < n:
                    j += 1
                if text[j] == "\n":
                    break
                buf.append(text[j])
                j += 1
            if j >= n or text[j] != '"':
                ln, col = pos_of(i)
                raise src.error(
                    "unclosed string: the double quote opened here is never closed",
                    ln,
                    col,
                    hint='close it on the same line: "name"',
                )
            add("string", "".join(buf), text[i : j + 1], i)
            i = j + 1
            expect_operand = False
            continue
        m = _NUM_RE.match(text, i)
        if m:
            digits = m.group()
            if len(digits) > 19 or int(digits) > MAX_INT:
                ln, col = pos_of(i)
                shown = digits if len(digits) <= 30 else f"{digits[:12]}...({len(digits)} digits)"
                raise src.error(
                    f"integer {shown} is too large: integers are 64-bit (at most 2**63 - 1)",
                    ln,
                    col,
                )
            add("num", int(digits), digits, i)
            i = m.end()
            expect_operand = False
            continue
        m = _WORD_RE.match(text, i)
        if m:
            word, start = m.group(), i
            i = m.end()
            if not spot_words or word in names:
                add("ident", word, word, start)
                expect_operand = False
                continue
            while word:
                low = word.lower()
                if low in ("true", "false"):
                    add("op", low, word, start)
                    expect_operand = False
                    break
                if word == "xor":
                    add("op", "xor", word, start)
                    expect_operand = True
                    break
                head = word[0]
                if expect_operand:
                    split = head in "FGX" and (len(word) == 1 or not word[1].isdigit())
                    split = split or word in ("U", "R", "V", "W", "M")
                else:
                    split = head in "FGXMRUVW"
                if split:
                    add("op", _CANON.get(head, head), head, start)
                    word, start = word[1:], start + 1
                    expect_operand = True
                    continue
                add("ident", word, word, start)
                expect_operand = False
                break
            continue
        if c == "$" and brackets and brackets[-1] == "bound":
            add("op", "$", "$", i)  # Spot's open upper bound: F[2:$] a
            i += 1
            expect_operand = True
            continue
        for p in _PUNCT:
            if text.startswith(p, i):
                break
        else:
            ln, col = pos_of(i)
            if c == "#":
                raise src.error(
                    "unknown character '#': comments start with '#' only in spec files",
                    ln,
                    col,
                    hint="SVA delays '##n' are not supported; use X[n]",
                )
            what = _SPOT_ONLY.get(c, repr(c))
            raise src.error(f"unknown character {what}", ln, col, hint=_char_hint(c))
        val = _CANON.get(p, p)
        if p == "[":
            prev = toks[-1] if toks else None
            bound = prev is not None and prev.kind == "op" and prev.text in ("X", "F", "G")
            brackets.append("bound" if bound else "index")
            expect_operand = True
        elif p == "]":
            kind = brackets.pop() if brackets else "index"
            expect_operand = kind == "bound"
        elif p in (")", "}"):
            expect_operand = False
        else:
            expect_operand = True
        add("op", val, p, i)
        i += len(p)
    ln, col = pos_of(n)
    toks.append(Token("eof", None, "", ln, col))
    return toks


def _char_hint(c: str) -> str | None:
    if c == "$":
        return "'$' is only the open upper bound of a range, as in F[2:$] f or G[2..$] f"
    if c == ".":
        return 'a name cannot start with "."; quote it: ".name"'
    if c == ";":
        return "SERE operators are not supported"
    return "quote unusual proposition names with double quotes"

"""Explicit limits on the sizes that a user's input sets.

A bound ``F[0..n]`` makes ``n + 2`` automaton states, an array ``pos[N]``
declares ``N`` variables, a ``forall`` over ``0..N-1`` writes ``N`` instances,
a domain ``lo..hi`` is compiled value by value, and a shield's look-ahead ``k``
and agent count grow its game exponentially. Past these limits the work would
run for hours or exhaust memory, so the input is refused at once with a message
that names the limit. Each limit can be raised for one run through its
environment variable (``MBDS_MAX_BOUND=5000 mbds compile ...``); the table is
in ``docs/spec-language.md``.

Integers in spec files and formulas are 64-bit: a literal past ``2**63 - 1`` is
an error (:data:`MAX_INT`); that is a property of the language, not a limit to
raise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from mbds_formal.errors import MbdsError

__all__ = [
    "Limit",
    "LIMITS",
    "MAX_BOUND",
    "MAX_ARRAY",
    "MAX_INSTANCES",
    "MAX_DOMAIN",
    "MAX_K",
    "MAX_AGENTS",
    "MAX_INT",
]

MAX_INT = 2**63 - 1
"""The largest integer literal of a spec or formula (64-bit signed)."""


@dataclass(frozen=True)
class Limit:
    """One limit: its environment variable, its default and what it bounds.

    Attributes:
        env: the environment variable that overrides the default (a positive integer).
        default: the limit when ``env`` is unset.
        what: what is counted, for messages ("the upper bound of X[n], F[a..b], G[a..b]").
    """

    env: str
    default: int
    what: str

    def value(self) -> int:
        """The limit in force: ``$env`` if set, else :attr:`default`.

        Raises:
            MbdsError: ``$env`` is set to something other than a positive integer.
        """
        raw = os.environ.get(self.env, "").strip()
        if not raw:
            return self.default
        try:
            v = int(raw.replace("_", ""))
        except ValueError:
            v = 0
        if v < 1:
            raise MbdsError(f"{self.env}={raw!r}: the limit must be a positive integer")
        return v

    def exceeded(self, n: int) -> bool:
        """Whether ``n`` is over the limit in force."""
        return n > self.value()

    def message(self, subject: str) -> str:
        """``"<subject> is over the limit of L (<what>, MBDS_...)"``."""
        return f"{subject} is over the limit of {self.value()} ({self.what}, {self.env})"

    @property
    def hint(self) -> str:
        """How to raise the limit."""
        return f"to allow more, set the environment variable {self.env}"


MAX_BOUND = Limit("MBDS_MAX_BOUND", 1000, "the upper bound of X[n], F[a..b], G[a..b]")
MAX_ARRAY = Limit("MBDS_MAX_ARRAY", 10_000, "elements of one array declaration")
MAX_INSTANCES = Limit(
    "MBDS_MAX_INSTANCES", 100_000, "index combinations one forall/exists enumerates"
)
MAX_DOMAIN = Limit("MBDS_MAX_DOMAIN", 65_536, "values of one integer domain")
MAX_K = Limit("MBDS_MAX_K", 10, "the look-ahead k of a shield")
MAX_AGENTS = Limit("MBDS_MAX_AGENTS", 256, "agents of a gridworld run")

LIMITS = (MAX_BOUND, MAX_ARRAY, MAX_INSTANCES, MAX_DOMAIN, MAX_K, MAX_AGENTS)
"""Every limit, in the order of the table in ``docs/spec-language.md``."""

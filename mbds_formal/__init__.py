"""mbds-formal: a formal-methods toolkit for safe multi-agent reinforcement learning.

Stages (see ``ARCHITECTURE``): :mod:`mbds_formal.ltl` (spec files, parsing,
classification), :mod:`mbds_formal.automata` (safety automata, HOA),
:mod:`mbds_formal.symbolic` (BDDs), :mod:`mbds_formal.games` (GR(1) and bounded
safety games), :mod:`mbds_formal.shields`, :mod:`mbds_formal.marl`.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]

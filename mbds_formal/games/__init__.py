"""games stage: one arena type, and the solvers, strategies and formats over it."""

from mbds_formal.games.arena import GameSpec, GR1Game, InitMode, build_game
from mbds_formal.games.counter import (
    CounterStrategy,
    EnvLayer,
    counter_trace,
    env_attractor_layers,
    env_winning_layers,
    env_winning_region,
    extract_counter_strategy,
)
from mbds_formal.games.gr1 import GR1Result, Layer, solve_gr1
from mbds_formal.games.safety import attractor, attractor_layers, bounded_safety, safety_winning
from mbds_formal.games.slugs import parse_slugsin, read_slugsin, write_slugsin
from mbds_formal.games.strategy import (
    SymbolicStrategy,
    check_strategy,
    enumerate_strategy,
    extract_strategy,
    strategy_to_dot,
    strategy_to_json,
    strategy_to_slugs_json,
)
from mbds_formal.games.structured import parse_structuredslugs, read_structuredslugs

__all__ = [
    "GR1Game",
    "GameSpec",
    "InitMode",
    "build_game",
    "solve_gr1",
    "GR1Result",
    "Layer",
    "attractor",
    "attractor_layers",
    "safety_winning",
    "bounded_safety",
    "SymbolicStrategy",
    "extract_strategy",
    "enumerate_strategy",
    "check_strategy",
    "strategy_to_json",
    "strategy_to_dot",
    "strategy_to_slugs_json",
    "counter_trace",
    "env_attractor_layers",
    "CounterStrategy",
    "EnvLayer",
    "env_winning_layers",
    "env_winning_region",
    "extract_counter_strategy",
    "read_slugsin",
    "parse_slugsin",
    "write_slugsin",
    "read_structuredslugs",
    "parse_structuredslugs",
]

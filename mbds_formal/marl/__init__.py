"""marl stage: shielded multi-agent reinforcement learning on PettingZoo environments."""

from mbds_formal.marl.monitor import RuntimeMonitor, Violation
from mbds_formal.marl.wrapper import MonitoredParallelEnv, ShieldableEnv, ShieldedParallelEnv

__all__ = [
    "MonitoredParallelEnv",
    "RuntimeMonitor",
    "ShieldableEnv",
    "ShieldedParallelEnv",
    "Violation",
]

"""marl stage: shielded multi-agent reinforcement learning on PettingZoo environments."""

from mbds_formal.marl.wrapper import ShieldableEnv, ShieldedParallelEnv

__all__ = ["ShieldableEnv", "ShieldedParallelEnv"]

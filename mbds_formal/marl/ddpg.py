"""Independent DDPG, one learner per agent, with discrete actions through a
straight-through Gumbel-softmax (as the original MADDPG code's ``ddpg`` baseline:
``local_q_func=True``, each critic sees only its own agent).

Every agent ``i`` has an actor ``mu_i(o_i) -> logits`` and a critic
``Q_i(o_i, a_i) -> value`` (``a_i`` one-hot), each with a target copy; they share one
replay of joint transitions but read only their own agent's columns. Training
(:meth:`DDPG.update_agent`), top to bottom, per agent:

1. sample ``batch_size`` transitions (uniform, with replacement);
2. critic: ``y = r_i + gamma (1 - done_i) Q_i'(o_i', a_i')`` with ``a_i'`` a Gumbel-softmax
   sample of the target actor on ``o_i'``; minimise ``(Q_i(o_i, a_i) - y)^2``;
3. actor: maximise ``Q_i(o_i, g(mu_i(o_i)))`` (``g``: the straight-through sample), plus
   ``actor_reg`` times the mean squared logits;
4. soft updates of both targets with ``tau``.

Hyper-parameters and seeding: :class:`DDPGConfig` and
:class:`~mbds_formal.marl.deep.ActorCritic` (where each default comes from). The
interface, the replay and checkpoints: :mod:`mbds_formal.marl.deep`. Needs ``torch``
(the ``learn`` extra).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from mbds_formal.marl.deep import ActorCritic, ActorCriticConfig, gumbel_softmax, soft_update

__all__ = ["DDPG", "DDPGConfig"]


@dataclass(frozen=True)
class DDPGConfig(ActorCriticConfig):
    """DDPG's hyper-parameters: the fields and defaults (each with its source in the
    original MADDPG code) of :class:`~mbds_formal.marl.deep.ActorCriticConfig`."""


class DDPG(ActorCritic):
    """Independent DDPG: agent ``i``'s critic sees ``(o_i, a_i)`` (module docstring).

    Args:
        spaces: the agents and their sizes (:meth:`~mbds_formal.marl.deep.Spaces.of`).
        config: hyper-parameters (default :class:`DDPGConfig`).
        seed: every random number the learner draws derives from it.
    """

    name: ClassVar[str] = "ddpg"
    config_class: ClassVar[type[ActorCriticConfig]] = DDPGConfig

    def critic_inputs(self, i: int) -> int:
        return self.spaces.obs_sizes[i] + self.spaces.max_actions

    def update_agent(self, i: int) -> dict[str, float]:
        cfg, mask, name = self.config, self.masks[i], self.spaces.agents[i]
        # 1. a sample of agent i's columns
        b = self.batch()
        obs, nxt = b[f"obs{i}"], b[f"next{i}"]
        act = self.one_hot(b[f"act{i}"])
        rew, done = b[f"rew{i}"], b[f"done{i}"]

        # 2. the critic, towards the target networks' one-step bootstrap
        with torch.no_grad():
            next_logits = self.target_actors[i](nxt)
            next_act = gumbel_softmax(
                next_logits, mask=mask, temperature=cfg.temperature, generator=self.generator
            )
            q_next = self.target_critics[i](torch.cat([nxt, next_act], dim=1)).squeeze(-1)
            y = rew + cfg.gamma * (1.0 - done) * q_next
        q = self.critics[i](torch.cat([obs, act], dim=1)).squeeze(-1)
        critic_loss = nn.functional.mse_loss(q, y)
        self.step_optimizer(self.critic_opts[i], self.critics[i], critic_loss)

        # 3. the actor, through the critic and the straight-through sample
        logits = self.actors[i](obs)
        sample = gumbel_softmax(
            logits, mask=mask, temperature=cfg.temperature, generator=self.generator
        )
        value = self.critics[i](torch.cat([obs, sample], dim=1)).mean()
        actor_loss = -value + cfg.actor_reg * logits[:, mask].pow(2).mean()
        self.step_optimizer(self.actor_opts[i], self.actors[i], actor_loss)

        # 4. the targets follow slowly
        soft_update(self.target_critics[i], self.critics[i], cfg.tau)
        soft_update(self.target_actors[i], self.actors[i], cfg.tau)
        return {
            f"{name}/critic": float(critic_loss.item()),
            f"{name}/actor": float(actor_loss.item()),
        }

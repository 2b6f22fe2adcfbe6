"""MADDPG (Lowe et al. 2017): decentralized actors, centralized critics, discrete actions
through a straight-through Gumbel-softmax, as in the original code (openai/maddpg).

Every agent ``i`` has an actor ``mu_i(o_i) -> logits`` (it acts on its own observation)
and a critic ``Q_i(o_1..o_N, a_1..a_N) -> value`` that sees every agent's observation
and (one-hot) action, each with a target copy. Training (:meth:`MADDPG.update_agent`),
top to bottom, per agent, each agent on its own sample (as the original draws one
index per agent and reads every agent's columns at it):

1. sample ``batch_size`` joint transitions (uniform, with replacement);
2. critic: ``y = r_i + gamma (1 - done_i) Q_i'(o', a')`` where every ``a_j'`` is a
   Gumbel-softmax sample of agent ``j``'s target actor on ``o_j'``; minimise
   ``(Q_i(o, a) - y)^2`` with ``a`` the stored joint action;
3. actor: maximise ``Q_i(o, a_1, .., g(mu_i(o_i)), .., a_N)`` (agent ``i``'s stored action
   replaced by its actor's straight-through sample ``g``), plus ``actor_reg`` times the
   mean squared logits;
4. soft updates of both of agent ``i``'s targets with ``tau``.

Hyper-parameters and seeding: :class:`MADDPGConfig` and
:class:`~mbds_formal.marl.deep.ActorCritic`. The interface, the replay and checkpoints:
:mod:`mbds_formal.marl.deep`. Needs ``torch`` (the ``learn`` extra).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import nn

from mbds_formal.marl.deep import ActorCritic, ActorCriticConfig, gumbel_softmax, soft_update

__all__ = ["MADDPG", "MADDPGConfig"]


@dataclass(frozen=True)
class MADDPGConfig(ActorCriticConfig):
    """MADDPG's hyper-parameters: the fields and defaults (each with its source in the
    original MADDPG code) of :class:`~mbds_formal.marl.deep.ActorCriticConfig`."""


class MADDPG(ActorCritic):
    """MADDPG: agent ``i``'s critic sees every observation and action (module docstring).

    Args:
        spaces: the agents and their sizes (:meth:`~mbds_formal.marl.deep.Spaces.of`).
        config: hyper-parameters (default :class:`MADDPGConfig`).
        seed: every random number the learner draws derives from it.
    """

    name: ClassVar[str] = "maddpg"
    config_class: ClassVar[type[ActorCriticConfig]] = MADDPGConfig

    def critic_inputs(self, i: int) -> int:
        return sum(self.spaces.obs_sizes) + len(self.spaces.agents) * self.spaces.max_actions

    def update_agent(self, i: int) -> dict[str, float]:
        cfg, name = self.config, self.spaces.agents[i]
        n = len(self.spaces.agents)
        # 1. a sample of joint transitions
        b = self.batch()
        obs = [b[f"obs{j}"] for j in range(n)]
        nxt = [b[f"next{j}"] for j in range(n)]
        acts = [self.one_hot(b[f"act{j}"]) for j in range(n)]
        rew, done = b[f"rew{i}"], b[f"done{i}"]

        # 2. the centralized critic, towards every target actor's next action
        with torch.no_grad():
            next_acts = [
                gumbel_softmax(
                    self.target_actors[j](nxt[j]),
                    mask=self.masks[j],
                    temperature=cfg.temperature,
                    generator=self.generator,
                )
                for j in range(n)
            ]
            q_next = self.target_critics[i](torch.cat(nxt + next_acts, dim=1)).squeeze(-1)
            y = rew + cfg.gamma * (1.0 - done) * q_next
        q = self.critics[i](torch.cat(obs + acts, dim=1)).squeeze(-1)
        critic_loss = nn.functional.mse_loss(q, y)
        self.step_optimizer(self.critic_opts[i], self.critics[i], critic_loss)

        # 3. agent i's actor, the others' stored actions held fixed
        logits = self.actors[i](obs[i])
        mask = self.masks[i]
        sample = gumbel_softmax(
            logits, mask=mask, temperature=cfg.temperature, generator=self.generator
        )
        joint = acts[:i] + [sample] + acts[i + 1 :]
        value = self.critics[i](torch.cat(obs + joint, dim=1)).mean()
        actor_loss = -value + cfg.actor_reg * logits[:, mask].pow(2).mean()
        self.step_optimizer(self.actor_opts[i], self.actors[i], actor_loss)

        # 4. the targets follow slowly
        soft_update(self.target_critics[i], self.critics[i], cfg.tau)
        soft_update(self.target_actors[i], self.actors[i], cfg.tau)
        return {
            f"{name}/critic": float(critic_loss.item()),
            f"{name}/actor": float(actor_loss.item()),
        }

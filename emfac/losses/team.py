"""HARL's team critic losses for HATD3 / HADDPG (``algo.loss: td3_team`` / ``ddpg_team``): TD3
or DDPG on the one team critic of ``emfac.modules.team_critic``, on the mean defender reward.
"""
from __future__ import annotations

from torchrl.objectives import DDPGLoss

from emfac.losses import TwinCriticTD3Loss, offpolicy, with_critic_context
from emfac.modules.critic_inputs import ACTION
from emfac.modules.team_critic import TEAM_VALUE, team_qvalue

TEAM_REWARD, TEAM_DONE, TEAM_TERMINATED = "team_reward", "team_done", "team_terminated"
TEAM_KEYS = {"state_action_value": TEAM_VALUE, "reward": TEAM_REWARD, "done": TEAM_DONE,
             "terminated": TEAM_TERMINATED}


def add_team_targets(td):
    """The team transition, as HARL's shared reward: r = mean_i r_i, done / terminated when
    every defender is (a spent defender gets reward 0, so the mean counts it as 0)."""
    nxt = td.get("next")
    nxt.set(TEAM_REWARD, nxt.get(("defenders", "reward")).mean(-2))
    nxt.set(TEAM_DONE, nxt.get(("defenders", "done")).all(-2))
    nxt.set(TEAM_TERMINATED, nxt.get(("defenders", "terminated")).all(-2))
    return td


def _team_offpolicy(loss, value_loss, actor_loss, critic_name, cfg):
    return offpolicy(loss, lambda td: value_loss(add_team_targets(td)), actor_loss, critic_name,
                     TEAM_KEYS, cfg, per_agent=False)


def td3_team_loss(actor, qvalue, action_spec, cfg):
    """TD3 with HARL's one team critic (twin): Q(s, a_1..a_n) on the mean defender reward.
    Of the per-agent critic the trainer built (``qvalue``) only the input builder is used."""
    a, q = cfg.algo, team_qvalue(qvalue, cfg)
    loss = TwinCriticTD3Loss(
        with_critic_context(actor, q), q, action_spec=action_spec,
        num_qvalue_nets=a.num_qvalue_nets, policy_noise=a.policy_noise,
        noise_clip=a.noise_clip, loss_function=a.loss_function,
        deactivate_vmap=not a.vmap_critics,
    )
    loss.set_keys(action=ACTION)
    return _team_offpolicy(loss, loss.value_loss, loss.actor_loss, "qvalue_network_params", cfg)


def ddpg_team_loss(actor, qvalue, action_spec, cfg):
    """DDPG with HARL's one team critic (see ``td3_team``)."""
    q = team_qvalue(qvalue, cfg)
    loss = DDPGLoss(with_critic_context(actor, q), q, loss_function=cfg.algo.loss_function,
                    delay_actor=True)
    return _team_offpolicy(loss, loss.loss_value, loss.loss_actor, "value_network_params", cfg)


__all__ = ["TEAM_KEYS", "add_team_targets", "ddpg_team_loss", "td3_team_loss"]

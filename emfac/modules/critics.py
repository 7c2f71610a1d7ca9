"""Q-networks: a critic-input builder followed by a per-agent MLP."""
from __future__ import annotations

from tensordict.nn import TensorDictModule, TensorDictSequential

from emfac.modules.critic_inputs import CRITIC_INPUT
from emfac.modules.mlp import make_mlp, network_options, obs_type_index
from emfac.registry import CRITIC_INPUTS

STATE_ACTION_VALUE = ("defenders", "state_action_value")


def make_qvalue(info: dict, cfg, builder=None) -> TensorDictSequential:
    """The recipe's critic: its input builder (``algo.critic_input``, or ``builder`` when the
    learner made it) and a per-agent MLP writing ``STATE_ACTION_VALUE`` ``(*B, n, 1)``."""
    if builder is None:
        builder = CRITIC_INPUTS.get_or_raise(cfg.algo.critic_input)(info, cfg)
    mlp = make_mlp(
        cfg.algo.mlp, info["n_agents"], builder.out_dim, 1,
        hidden=list(cfg.algo.hidden), activation=cfg.algo.activation,
        **network_options(cfg, obs_type_index(info) if builder.obs_first else None,
                          agent_id=not builder.obs_first),
    )
    head = TensorDictModule(mlp, in_keys=[CRITIC_INPUT], out_keys=[STATE_ACTION_VALUE])
    return TensorDictSequential(builder, head)

"""Actors: observation -> action in [-1, 1], a network per agent (one shared network with
``algo.share_params``)."""
from __future__ import annotations

from tensordict.nn import TensorDictModule

from emfac.modules.mlp import make_mlp, network_options, obs_type_index

OBS = ("defenders", "observation")
ACTION = ("defenders", "action")


def mlp_actor(info: dict, cfg) -> TensorDictModule:
    """Deterministic tanh actor over the raw observation (the actor never sees critic inputs)."""
    net = make_mlp(
        cfg.algo.mlp, info["n_agents"], info["obs_dim"], info["action_dim"],
        hidden=list(cfg.algo.hidden), activation=cfg.algo.activation, out_activation="tanh",
        **network_options(cfg, obs_type_index(info), float(cfg.algo.actor_out_gain)),
    )
    return TensorDictModule(net, in_keys=[OBS], out_keys=[ACTION])

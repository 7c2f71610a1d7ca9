"""BenchMARL's IDDPG or MADDPG on VMAS navigation with ``iddpg_navigation``'s and
``maddpg_navigation``'s settings, run inside the peer's own virtual environment by
``benchmarks/peers.py``; prints one JSON line.

    .peers/benchmarl/bin/python benchmarks/peer_benchmarl.py --algo iddpg --seed 0 --frames 300000

The settings, key by key against ``recipes/base.yaml``, ``recipes/envs/navigation.yaml`` and
the algorithms' recipes (with the overrides ``benchmarks/peers.py`` gives this trainer, marked
"ours:"), BenchMARL's key first:

- task: VMAS ``navigation``, 3 agents, the scenario's own defaults (``shared_rew: True``:
  BenchMARL's navigation file says False, this trainer builds the scenario with VMAS's
  defaults), continuous actions in VMAS's [-1, 1] force;
- episodes truncated at 100 steps by TorchRL's ``StepCounter``, as ours (a time limit is done,
  not terminated: the TD target bootstraps); BenchMARL's VMAS task would give VMAS its
  ``max_steps``, which marks the time limit as terminated, so a task class of this file
  (:class:`NavigationTruncated`) keeps ``max_steps`` from VMAS and adds the ``StepCounter``;
- ``off_policy_n_envs_per_worker: 32`` (env.num_envs), ``off_policy_collected_frames_per_batch:
  1024`` (trainer.frames_per_batch), ``off_policy_n_optimizer_steps: 64``
  (trainer.updates_per_batch), ``off_policy_train_batch_size: 256`` (trainer.batch_size),
  ``off_policy_memory_size: 100 000`` (trainer.buffer_size), ``off_policy_init_random_frames:
  4096`` (trainer.init_random_frames: uniform random actions first);
- BenchMARL updates from its first collection on: ours ``trainer.learning_starts=1024``;
- ``gamma: 0.99``, ``polyak_tau: 0.05`` (trainer.tau), one soft target update per gradient
  update (algo.policy_delay 1), ``loss_function: l2``, ``delay_value: True``;
- ``lr: 0.001`` (trainer.critic_lr) and the actor's optimiser set to 0.0005
  (trainer.actor_lr) after the experiment is built (BenchMARL has one ``lr``), Adam with
  ``adam_eps: 1e-8`` (torch's default, ours), ``clip_grad_val: null`` (trainer.max_grad_norm);
- ``exploration_eps_init`` and ``exploration_eps_end: 0.1``: Gaussian noise of std 0.1 on the
  [-1, 1] action, constant (algo.exploration_noise);
- actor and critic MLPs ``num_cells: [128, 128]`` with ``torch.nn.ReLU`` (algo.hidden,
  algo.activation), a tanh onto the action range (``use_tanh_mapping``), shared across the
  agents (``share_policy_params``, ``share_param_critic``; algo.share_params);
- MADDPG: no action penalty (ours: ``algo.action_penalty=0``);
- ``evaluation: False``, no loggers, no checkpoints; one torch thread.

Not matched: BenchMARL's DDPG takes the TD target's action from the online actor (TorchRL's
``DDPGLoss`` with ``delay_actor=False``), this trainer from a target actor; MADDPG's shared
centralised critic is one network over every agent's observation and action that gives each
agent the same value, ours gives agent i its own value over ``[o_i, a_i, state, a_-i]``
(algo.critic_input agent_global); BenchMARL computes (without clipping) the gradient norm
after every backward pass; the networks' initialisation is each library's own.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch
from benchmarl.environments.vmas.common import VmasClass
from torchrl.envs import StepCounter
from torchrl.envs.libs.vmas import VmasEnv

SETTINGS = {
    "off_policy_n_envs_per_worker": 32,
    "off_policy_collected_frames_per_batch": 1024,
    "off_policy_n_optimizer_steps": 64,
    "off_policy_train_batch_size": 256,
    "off_policy_memory_size": 100_000,
    "off_policy_init_random_frames": 4096,
    "off_policy_use_prioritized_replay_buffer": False,
    "gamma": 0.99,
    "lr": 0.001,
    "adam_eps": 1e-8,
    "clip_grad_norm": True,
    "clip_grad_val": None,
    "soft_target_update": True,
    "polyak_tau": 0.05,
    "exploration_eps_init": 0.1,
    "exploration_eps_end": 0.1,
    "share_policy_params": True,
    "prefer_continuous_actions": True,
    "evaluation": False,
    "render": False,
    "loggers": [],
    "create_json": False,
    "checkpoint_interval": 0,
    "checkpoint_at_end": False,
}
ACTOR_LR = 0.0005
HIDDEN = [128, 128]
MAX_STEPS = 100


class NavigationTruncated(VmasClass):
    """VMAS navigation without VMAS's own time limit, truncated by ``StepCounter``."""

    def get_env_fun(self, num_envs, continuous_actions, seed, device):
        config = {k: v for k, v in self.config.items() if k != "max_steps"}
        return lambda: VmasEnv(scenario="navigation", num_envs=num_envs,
                               continuous_actions=continuous_actions, seed=seed, device=device,
                               categorical_actions=True, clamp_actions=True, **config)

    def get_env_transforms(self, env):
        return [StepCounter(max_steps=int(self.config["max_steps"]))]


def build(algo: str, seed: int, frames: int, folder: str):
    """The BenchMARL experiment, built (not run)."""
    from benchmarl.algorithms import IddpgConfig, MaddpgConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    stock = VmasTask.NAVIGATION.get_from_yaml()
    task = NavigationTruncated(name=stock.name, config={
        **stock.config, "n_agents": 3, "max_steps": MAX_STEPS, "shared_rew": True})
    config = ExperimentConfig.get_from_yaml()
    for key, value in {**SETTINGS, "max_n_frames": frames, "save_folder": folder}.items():
        assert hasattr(config, key), key
        setattr(config, key, value)
    config.max_n_iters = None
    algorithm = {"iddpg": IddpgConfig, "maddpg": MaddpgConfig}[algo].get_from_yaml()
    algorithm.share_param_critic = True
    algorithm.loss_function = "l2"
    algorithm.delay_value = True
    algorithm.use_tanh_mapping = True
    model = MlpConfig.get_from_yaml()
    model.num_cells = list(HIDDEN)
    model.activation_class = torch.nn.ReLU
    model.layer_class = torch.nn.Linear
    experiment = Experiment(task=task, algorithm_config=algorithm, model_config=model,
                            critic_model_config=model, seed=seed, config=config)
    for group in experiment.optimizers.values():  # BenchMARL has one lr: the actor's is ours
        for g in group["loss_actor"].param_groups:
            g["lr"] = ACTOR_LR
    return experiment


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--algo", choices=["iddpg", "maddpg"], default="iddpg")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=300_000)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=100_000)
    a = p.parse_args()
    torch.set_num_threads(1)
    import benchmarl
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with tempfile.TemporaryDirectory() as tmp:
        experiment = build(a.algo, a.seed, a.frames, tmp)
        start = time.perf_counter()
        experiment.run()
        wall = time.perf_counter() - start
        (group,) = experiment.group_map
        actor = experiment.algorithm.get_policy_for_loss(group)

        @torch.no_grad()
        def policy(obs):
            td = TensorDict({(group, "observation"): torch.stack(obs, -2)}, [len(obs[0])])
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                act = actor(td).get((group, "action"))  # TanhDelta: already in the force range
            return list(act.unbind(-2))

        sys.path.insert(0, str(Path(__file__).parent))
        from peer_eval import evaluate_vmas

        ev = evaluate_vmas(policy, episodes=a.eval_episodes, seed=a.eval_seed,
                           max_steps=MAX_STEPS)
    updates = experiment.n_iters_performed * SETTINGS["off_policy_n_optimizer_steps"]
    print(json.dumps({"side": f"BenchMARL {benchmarl.__version__}", "algo": a.algo,
                      "seed": a.seed, "frames": int(experiment.total_frames), "wall_s": wall,
                      "updates": updates, **ev}))


if __name__ == "__main__":
    main()

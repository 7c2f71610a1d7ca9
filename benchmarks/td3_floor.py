"""The TD3 update beside the plainest torch update of the same arithmetic, in one run.

    .venv/bin/python -m benchmarks.td3_floor [--recipes itd3_pendulum itd3_5v5]
        [--updates 40] [--rounds 5] [--threads 1]

For each recipe, ``Trainer.update`` (TorchRL's replay sample aside: the minibatches are drawn
before the clock starts) beside a TD3 update written as Stable-Baselines3 writes it: plain
``nn.Linear`` MLPs (TorchRL's ``MLP``) of the recipe's layer sizes (read off its actor and critics), the
same rows per minibatch (batch x agents), twin critics, a delayed actor step and the soft
target update as one ``torch._foreach_lerp_``, two Adam optimisers, no tensordict. The plain
side is the floor any TorchRL-based update of that size can reach on this machine; the ratio
says how much of the update is dispatch around the arithmetic. The two alternate per round
(``--updates`` each), and the median over the rounds is printed; each recipe runs in a
process of its own.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import time

import torch
from torch import nn
from torchrl.modules import MLP

from emfac.recipes import compose
from emfac.trainer import Trainer

from .peers import in_turn


def layer_sizes(params, prefix: str) -> list[int]:
    """``[in, hidden..., out]`` of the MLP whose weights are named ``<prefix>...weight``,
    from their ``(..., in, out)`` shapes."""
    shapes = [p.shape for name, p in params if name.startswith(prefix) and name.endswith("weight")]
    return [int(shapes[0][-2])] + [int(s[-1]) for s in shapes]


def mlp(sizes: list[int]) -> MLP:
    """TorchRL's plain ``nn.Sequential`` of ``nn.Linear`` and ReLU with these sizes."""
    return MLP(in_features=sizes[0], out_features=sizes[-1], num_cells=sizes[1:-1],
               activation_class=nn.ReLU)


class PlainTD3:
    """Fujimoto et al.'s TD3 update on ``(rows, in)`` tensors: what Stable-Baselines3 runs."""

    def __init__(self, actor_sizes, critic_sizes, gamma, tau, policy_noise, noise_clip,
                 actor_lr, critic_lr, delay=2):
        self.actor = nn.Sequential(mlp(actor_sizes), nn.Tanh())
        self.critics = nn.ModuleList([mlp(critic_sizes), mlp(critic_sizes)])
        self.actor_t, self.critics_t = copy.deepcopy(self.actor), copy.deepcopy(self.critics)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=actor_lr)
        self.critic_opt = torch.optim.Adam(self.critics.parameters(), lr=critic_lr)
        self.gamma, self.tau, self.delay = gamma, tau, delay
        self.policy_noise, self.noise_clip = policy_noise, noise_clip
        self.online = [*self.actor.parameters(), *self.critics.parameters()]
        self.target = [*self.actor_t.parameters(), *self.critics_t.parameters()]
        self.steps = 0

    def update(self, obs, action, reward, next_obs, done) -> None:
        with torch.no_grad():
            noise = (torch.randn_like(action) * self.policy_noise).clamp(-self.noise_clip,
                                                                         self.noise_clip)
            next_action = (self.actor_t(next_obs) + noise).clamp(-1, 1)
            x = torch.cat([next_obs, next_action], -1)
            q_next = torch.min(self.critics_t[0](x), self.critics_t[1](x))
            target = reward + self.gamma * (1 - done) * q_next
        x = torch.cat([obs, action], -1)
        loss = sum(nn.functional.mse_loss(q(x), target) for q in self.critics)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        self.steps += 1
        if self.steps % self.delay == 0:
            actor_loss = -self.critics[0](torch.cat([obs, self.actor(obs)], -1)).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self.target, self.online, self.tau)


def sides(recipe: str, updates: int):
    """The recipe's ``Trainer.update`` on its own replay, and the plain update of the same
    sizes on random tensors of the same rows, each as a callable running ``updates``."""
    cfg = compose(recipe, ["trainer.progress=false"])
    trainer = Trainer(cfg)
    with torch.no_grad():
        td = trainer.env.rollout(max(64, cfg.trainer.batch_size // int(cfg.env.num_envs) + 1),
                                 trainer.explore, break_when_any_done=False)
    trainer.buffer.extend(td)
    params = list(trainer.learner.named_parameters())
    actor_sizes = layer_sizes(params, "loss_module.actor_network_params")
    critic_sizes = layer_sizes(params, "loss_module.qvalue_network_params")
    t, a = cfg.trainer, cfg.algo
    plain = PlainTD3(actor_sizes, critic_sizes, t.gamma, t.tau, a.policy_noise, a.noise_clip,
                     t.actor_lr, t.critic_lr)
    rows = int(t.batch_size) * int(cfg.env.n_defenders)
    obs_dim, act_dim = actor_sizes[0], actor_sizes[-1]
    batch = [torch.randn(rows, obs_dim), torch.rand(rows, act_dim) * 2 - 1,
             torch.randn(rows, 1), torch.randn(rows, obs_dim), torch.zeros(rows, 1)]

    def ours():
        for b in trainer.buffer.sample_many(updates):
            trainer.update(b)

    def theirs():
        for _ in range(updates):
            plain.update(*batch)

    return ours, theirs, rows, actor_sizes, critic_sizes


def timed(fn, updates: int) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) / updates * 1e3


def measure(recipe: str, updates: int, rounds: int, threads: int) -> dict:
    torch.manual_seed(0)
    ours, theirs, n_rows, actor_sizes, critic_sizes = sides(recipe, updates)
    torch.set_num_threads(threads)
    ours(), theirs()  # warm-up
    t_ours, t_plain = [], []
    for k in range(rounds):
        for fn, out in in_turn([(ours, t_ours), (theirs, t_plain)], k):
            out.append(timed(fn, updates))
    return {"recipe": recipe, "rows": n_rows, "actor": actor_sizes, "critic": critic_sizes,
            "trainer_ms": statistics.median(t_ours), "plain_ms": statistics.median(t_plain)}


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipes", nargs="+", default=["itd3_pendulum", "itd3_5v5"])
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(measure(a.recipes[0], a.updates, a.rounds, a.threads)))
        return []
    rows = []
    for recipe in a.recipes:
        # one process per recipe: a recipe's environment and buffers do not slow the next
        out = subprocess.run([sys.executable, "-m", "benchmarks.td3_floor", "--child",
                              "--recipes", recipe, "--updates", str(a.updates),
                              "--rounds", str(a.rounds), "--threads", str(a.threads)],
                             capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{recipe}: {row['rows']} rows, actor {row['actor']}, critics {row['critic']}: "
              f"Trainer.update {row['trainer_ms']:.1f} ms, plain torch {row['plain_ms']:.1f} ms, "
              f"ratio {row['trainer_ms'] / row['plain_ms']:.2f}", flush=True)
    print(f"threads={a.threads} load1={os.getloadavg()[0]:.2f}")
    return rows


if __name__ == "__main__":
    main()

"""What a trained run has learnt: the critic's fit against Monte-Carlo returns and the
actor's action statistics per control paradigm (docs/learning.md).

    python -m emfac.diagnostics RUN_DIR [--games 64] [--head 50]
    python -m emfac.diagnostics planner_20v20       # a scripted recipe needs no run

Plays ``--games`` evaluation games with the deterministic actor (the evaluation seed) and
records every live defender-step. For each one it compares the first critic's value
``Q_1(s, pi(s))`` with the discounted return actually collected from there on,
``G_t = sum_k gamma^k r_{t+k}`` (the defender's own rewards until it is done). Returns near
the episode cap are cut short by the truncation, so the fit is reported on the first
``--head`` steps of each game, where ``gamma^head`` of the tail is what the cut can hide.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

ACTION = ("defenders", "action")


def _critic_value(trainer, td) -> torch.Tensor:
    """``Q_1`` of every agent ``(*B, n)`` at ``td``'s action (TD3: the first twin)."""
    m = trainer.learner.loss.module
    if hasattr(m, "qvalue_network"):
        net, params = m.qvalue_network, m.qvalue_network_params[0]
    else:
        net, params = m.value_network, m.value_network_params
    with params.to_module(net, preserve_module_state=False):
        out = net(td.select(*net.in_keys, strict=False))
    q = out.get(net.out_keys[-1])
    if q.dim() == len(td.batch_size) + 1:  # a team critic: one value for every agent
        q = q.unsqueeze(-2).expand(*q.shape[:-1], trainer.info["n_agents"], 1)
    return q.squeeze(-1)


def discounted_returns(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = r_t + gamma (1 - done_t) G_{t+1}`` backwards over the first dim ``(T, ...)``;
    a step's ``done`` cuts the return after its own reward (the agent is out)."""
    ret = torch.zeros_like(reward[0])
    out = torch.empty_like(reward)
    for t in reversed(range(reward.shape[0])):
        ret = reward[t] + gamma * (~done[t]).to(reward.dtype) * ret
        out[t] = ret
    return out


@torch.no_grad()
def rollout_stats(trainer, games: int = 64, head: int = 50) -> dict:
    """The critic-fit and action statistics of ``trainer``'s current actor and critic."""
    from emfac.envs import make_env

    cfg = trainer.cfg
    gamma = float(cfg.trainer.gamma)
    env = make_env(cfg, games, seed=int(cfg.eval.seed))
    td = env.reset()
    finished = torch.zeros(games, dtype=torch.bool)
    steps = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(int(cfg.eval.max_steps)):
            td = trainer.actor(td)
            q = _critic_value(trainer, td) if trainer.learn else None
            td, nxt_root = env.step_and_maybe_reset(td)
            nxt = td["next"]
            live = ~td.get(("defenders", "done")).squeeze(-1)
            steps.append({
                "q": q, "reward": nxt.get(("defenders", "reward")).squeeze(-1),
                "done": nxt.get(("defenders", "done")).squeeze(-1),
                "live": live & ~finished.unsqueeze(-1),
                "action": td.get(ACTION), "type": td.get(("defenders", "dynamics_type")),
                "collided": nxt.get(("defenders", "collided")).squeeze(-1),
            })
            finished |= nxt["done"].reshape(games)
            if finished.all():
                break
            td = nxt_root
    T = len(steps)
    G = discounted_returns(torch.stack([s["reward"] for s in steps]),
                           torch.stack([s["done"] for s in steps]), gamma)
    live = torch.stack([s["live"] for s in steps])
    heads = torch.zeros_like(live)
    heads[:head] = True
    sel = live & heads
    out = {"games": games, "steps": T, "defender_steps": int(live.sum())}
    if trainer.learn:
        Q = torch.stack([s["q"] for s in steps])
        q, g = Q[sel].double(), G[sel].double()
        out.update(
            q_mean=q.mean().item(), mc_return_mean=g.mean().item(),
            q_bias=(q - g).mean().item(), q_rmse=(q - g).pow(2).mean().sqrt().item(),
            q_mc_corr=torch.corrcoef(torch.stack([q, g]))[0, 1].item(),
        )
    out.update(collision_stats(torch.stack([s["collided"] for s in steps]) & live, live))
    a = torch.stack([s["action"] for s in steps])  # (T, E, n, 2)
    ty = torch.stack([s["type"] for s in steps])
    from perimeter_defense.dynamics import PARADIGM_NAMES, dynamics_table

    paradigm = torch.tensor([t.paradigm for t in dynamics_table()])[ty]  # the env's table
    for k, name in enumerate(PARADIGM_NAMES):
        m = live & (paradigm == k)
        if m.any():
            x = a[m]  # (k, 2): (yaw, pitch) commands
            out[f"{name}_mean_action"] = [round(v, 3) for v in x.mean(0).tolist()]
            out[f"{name}_abs_action"] = [round(v, 3) for v in x.abs().mean(0).tolist()]
            out[f"{name}_saturated"] = [round(v, 3) for v in (x.abs() > 0.99).float().mean(0)
                                        .tolist()]
    if getattr(trainer.learner, "components", None) is not None:  # EMFAC's E_a, D_s, f_att, D_R
        out.update(encoder_stats(trainer.learner.components.encoder, a[live], ty[live]))
    return out


def collision_stats(collided: torch.Tensor, live: torch.Tensor, spawn_steps: int = 5) -> dict:
    """Where the collisions happen, from ``collided`` and ``live`` ``(T, E, n)`` (decisions,
    games, defenders): the collided share of live defender-steps; the games with any; the
    share of collided defender-steps in the first ``spawn_steps`` decisions (defenders that
    start close together); and how many decisions in a row a defender stays collided
    (median and longest run), which tells a crossing (1-2) from a pair flying side by side.
    A step counts as collided when the defender is within d_safe of another at the end of the
    decision; the runs' ``collision_rate`` counts every simulation step, so the two differ
    by the collisions that begin and end inside one action repeat.

    >>> c = torch.tensor([1, 1, 1, 0, 0, 0, 1], dtype=torch.bool).view(7, 1, 1)
    >>> collision_stats(c, torch.ones_like(c), spawn_steps=2)["collision_run_max"]
    3
    """
    T, E, n = collided.shape
    total = int(collided.sum())
    out = {"collision_rate": total / max(int(live.sum()), 1),
           "collision_games": int(collided.any(0).any(-1).sum())}
    if total == 0:
        return out
    out["collision_spawn_share"] = round(collided[:spawn_steps].sum().item() / total, 3)
    # run lengths: a run starts where a step is collided and the one before it is not
    flat = collided.reshape(T, E * n).T  # (E n, T)
    start = flat & ~torch.nn.functional.pad(flat, (1, 0))[:, :-1]
    end = flat & ~torch.nn.functional.pad(flat, (0, 1))[:, 1:]
    t = torch.arange(T).expand_as(flat)
    runs = (t[end] - t[start] + 1).float()  # starts and ends pair up row by row, in order
    out["collision_run_median"] = runs.median().item()
    out["collision_run_max"] = int(runs.max())
    return out


def encoder_stats(encoder, action: torch.Tensor, types: torch.Tensor,
                  max_samples: int = 4096) -> dict:
    """How much of the raw action ``a`` (``(N, 2)``) the high-level action
    ``a_hat = E_a(a, type)`` (``(N, h)``) keeps, at the given (action, type) pairs.

    - ``encoder_sv1_median``, ``encoder_sv2_median``, ``encoder_sv2_p05``: singular values of
      the Jacobian ``d a_hat / d a`` (``h x 2``), largest and smallest, median and 5th
      percentile over the pairs. A smallest singular value near 0 means ``a_hat`` is blind to
      some direction of the action there: a critic reading ``a_hat`` cannot tell those
      actions apart and gives the actor no gradient along it.
    - ``encoder_action_r2``: the share of the action's variance that an affine map of
      ``a_hat`` recovers, fitted per type (least squares), averaged over the types weighted by
      their pairs; 1 for an injective affine encoder, near 0 for one that ignores the action.
      A nonlinear encoder can keep the action and still score below 1.
    """
    action, types = action.reshape(-1, action.shape[-1]).float(), types.reshape(-1).long()
    if action.shape[0] > max_samples:
        keep = torch.randperm(action.shape[0], generator=torch.Generator().manual_seed(0))
        action, types = action[keep[:max_samples]], types[keep[:max_samples]]

    with torch.enable_grad():
        a = action.clone().requires_grad_(True)
        a_hat = encoder.encode(a, types)  # rows are independent: one backward per output
        jac = torch.stack([torch.autograd.grad(a_hat[:, k].sum(), a, retain_graph=True)[0]
                           for k in range(a_hat.shape[-1])], -2)  # (N, h, 2)
    sv = torch.linalg.svdvals(jac.double())  # (N, 2), descending
    a_hat = a_hat.detach().double()
    explained, weight = 0.0, 0
    for t in types.unique():
        m = types == t
        count = int(m.sum())
        x, y = a_hat[m], action[m].double()
        if count <= x.shape[1] + 1:
            continue  # too few pairs of this type to fit h + 1 coefficients
        x1 = torch.cat([x, torch.ones_like(x[:, :1])], -1)
        fit = x1 @ torch.linalg.lstsq(x1, y).solution
        var = (y - y.mean(0)).pow(2).sum()
        r2 = 1.0 - ((y - fit).pow(2).sum() / var).item() if var > 0 else 1.0
        explained, weight = explained + r2 * count, weight + count
    return {
        "encoder_sv1_median": sv[:, 0].median().item(),
        "encoder_sv2_median": sv[:, -1].median().item(),
        "encoder_sv2_p05": sv[:, -1].quantile(0.05).item(),
        "encoder_action_r2": explained / weight if weight else float("nan"),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m emfac.diagnostics", description=__doc__)
    p.add_argument("run_dir", help="a trained run's folder, or a scripted recipe's name")
    p.add_argument("--games", type=int, default=64)
    p.add_argument("--head", type=int, default=50)
    args = p.parse_args(argv)
    from emfac.recipes import load_run_config
    from emfac.trainer import Trainer

    run_dir = Path(args.run_dir)
    if run_dir.is_dir():
        trainer = Trainer(load_run_config(run_dir), run_dir)
        trainer.load_checkpoint()
    else:  # a scripted recipe (the planner, the rule-based defence) needs no run
        from emfac.errors import RecipeError
        from emfac.recipes import compose

        try:
            cfg = compose(args.run_dir)
        except RecipeError as e:
            p.error(f"{args.run_dir!r} is no run folder, and {e}")
        if cfg.algo.learn:
            p.error(f"{args.run_dir!r} is neither a run folder nor a scripted recipe "
                    "(a learner's statistics need its trained run)")
        trainer = Trainer(cfg)
    print(json.dumps(rollout_stats(trainer, args.games, args.head), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

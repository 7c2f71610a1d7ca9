"""The off-policy trainer: Collector -> ObsOnceReplay -> TorchRL loss -> SoftUpdate.

The trainer knows no algorithm. A recipe names its parts and the trainer looks them up in
``emfac.registry``: the actor (``algo.actor``), the critic-input builder
(``algo.critic_input``), the loss wrapper (``algo.loss``), the actor update rule
(``algo.actor_update``) and any auxiliary losses (``algo.aux_losses``).
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate

import emfac.losses
import emfac.modules  # noqa: F401  (registers actors and critic inputs)
from emfac.envs import env_info, make_env
from emfac.evaluate import evaluate
from emfac.modules.critics import make_qvalue
from emfac.recipes import RecipeError
from emfac.registry import ACTOR_UPDATES, ACTORS, AUX_LOSSES, LOSSES
from emfac.replay import ObsOnceReplay

COLUMNS = [
    "frames", "episodes", "updates", "wall_time", "fps", "ups",
    "train_success_rate", "train_collision_rate", "train_reward", "loss_actor", "loss_critic",
    "eval_success_rate", "eval_collision_rate", "eval_test_reward",
]


def atomic_write(path: Path, data: bytes | str) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj, path: Path) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


# -- actor update rules -------------------------------------------------------------------
@ACTOR_UPDATES.register("simultaneous")
class SimultaneousActorUpdate:
    """All agents' actors take one step together on the summed actor loss."""

    def __init__(self, trainer):
        self.t = trainer

    def __call__(self, td) -> float:
        t = self.t
        loss = t.loss.actor_loss(td)
        t.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        t.clip(t.loss.actor_params)
        t.actor_opt.step()
        return loss.detach()


def make_optimizer(params, lr):
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # fused unsupported here
        return torch.optim.Adam(params, lr=lr, foreach=True)


class Trainer:
    def __init__(self, cfg, run_dir: Path | None = None):
        self.cfg = cfg
        self.run_dir = Path(run_dir) if run_dir is not None else None
        if cfg.trainer.num_threads:
            torch.set_num_threads(int(cfg.trainer.num_threads))
        # denormal floats made some updates 40x slower on this CPU (docs/trainer.md)
        torch.set_flush_denormal(True)
        torch.manual_seed(int(cfg.seed))
        self.frames = 0
        self.episodes = 0
        self.updates = 0
        self.rows = 0
        self.wall_time = 0.0
        self.hooks = {"checkpoint": []}  # callables(trainer) run after each checkpoint
        self.env = make_env(cfg, int(cfg.env.num_envs), seed=int(cfg.seed))
        self.info = env_info(self.env)
        self.actor = ACTORS.get_or_raise(cfg.algo.actor)(self.info, cfg)
        self.learn = bool(cfg.algo.learn)
        if self.learn:
            self._build_learner()

    # -- construction -----------------------------------------------------------------------
    def _build_learner(self):
        cfg, info = self.cfg, self.info
        self.qvalue = make_qvalue(info, cfg)
        self.loss = LOSSES.get_or_raise(cfg.algo.loss)(
            self.actor, self.qvalue, info["action_spec"], cfg)
        self.target_updater = SoftUpdate(self.loss.module, tau=float(cfg.trainer.tau))
        self.actor_opt = make_optimizer(self.loss.actor_params, cfg.trainer.actor_lr)
        self.critic_opt = make_optimizer(self.loss.critic_params, cfg.trainer.critic_lr)
        self.actor_update = ACTOR_UPDATES.get_or_raise(cfg.algo.actor_update)(self)
        steps_per_batch = cfg.trainer.frames_per_batch // cfg.env.num_envs
        self.buffer = ObsOnceReplay(
            cfg.trainer.buffer_size, cfg.trainer.batch_size, steps_per_batch, info["n_agents"])
        self.aux_losses = [AUX_LOSSES.get_or_raise(n)(self) for n in cfg.algo.aux_losses]
        sigma = float(cfg.algo.exploration_noise)
        self.noise = AdditiveGaussianModule(
            spec=info["action_spec"], sigma_init=sigma, sigma_end=sigma,
            annealing_num_steps=1, action_key=("defenders", "action"),
        )
        self.explore = TensorDictSequential(self.actor, self.noise)

    def clip(self, params):
        if self.cfg.trainer.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(params, float(self.cfg.trainer.max_grad_norm))

    # -- one gradient update ------------------------------------------------------------------
    def update(self, td=None) -> dict:
        if td is None:
            td = self.buffer.sample()
        lc = self.loss.value_loss(td)
        self.critic_opt.zero_grad(set_to_none=True)
        lc.backward()
        self.clip(self.loss.critic_params)
        self.critic_opt.step()
        self.updates += 1
        out = {"loss_critic": lc.detach()}
        if self.updates % self.loss.policy_delay == 0:
            out["loss_actor"] = self.actor_update(td)
            self.target_updater.step()
        for aux in self.aux_losses:
            out.update(aux(td) or {})
        return out

    # -- checkpoints ----------------------------------------------------------------------------
    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    def state_dict(self) -> dict:
        sd = {
            "frames": self.frames, "episodes": self.episodes, "updates": self.updates,
            "rows": self.rows, "wall_time": self.wall_time,
            "torch_rng": torch.get_rng_state(),
            "actor": self.actor.state_dict(),
        }
        if self.learn:
            sd.update(
                loss=self.loss.module.state_dict(),
                actor_opt=self.actor_opt.state_dict(),
                critic_opt=self.critic_opt.state_dict(),
                noise=self.noise.state_dict(),
                aux_losses=[a.state_dict() for a in self.aux_losses],
            )
        return sd

    def save_checkpoint(self) -> None:
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        if self.learn and self.cfg.checkpoint.save_buffer:
            # written first: last.pt only ever points at a complete buffer file
            atomic_torch_save({"frames": self.frames, "buffer": self.buffer.state_dict()},
                              self.ckpt_dir / "buffer.pt")
        atomic_torch_save(self.state_dict(), self.ckpt_dir / "last.pt")
        for hook in self.hooks["checkpoint"]:
            hook(self)

    def load_checkpoint(self, path: Path | None = None) -> None:
        path = Path(path) if path is not None else self.ckpt_dir / "last.pt"
        sd = torch.load(path, weights_only=True)
        self.frames, self.episodes = sd["frames"], sd["episodes"]
        self.updates, self.rows, self.wall_time = sd["updates"], sd["rows"], sd["wall_time"]
        torch.set_rng_state(sd["torch_rng"])
        try:
            self.actor.load_state_dict(sd["actor"])
            if self.learn:
                self.loss.module.load_state_dict(sd["loss"])
        except RuntimeError as e:
            raise RuntimeError(
                f"checkpoint {path} does not fit the networks of {self.cfg.recipe!r} (saved by "
                f"another recipe or an older version of emfac?): {str(e).splitlines()[0]}"
            ) from e
        if self.learn:
            self.actor_opt.load_state_dict(sd["actor_opt"])
            self.critic_opt.load_state_dict(sd["critic_opt"])
            self.noise.load_state_dict(sd["noise"])
            for aux, state in zip(self.aux_losses, sd.get("aux_losses", [])):
                aux.load_state_dict(state)
            bpath = path.parent / "buffer.pt"
            if self.cfg.checkpoint.save_buffer and bpath.exists():
                b = torch.load(bpath, weights_only=True)
                if b["frames"] == self.frames:
                    self.buffer.load_state_dict(b["buffer"])
        # the games go on from a fresh, differently seeded reset
        self.env.set_seed(int(self.cfg.seed) + 7919 * (self.frames + 1))

    # -- metrics ------------------------------------------------------------------------------
    def _open_metrics(self, resume: bool):
        path = self.run_dir / "metrics.csv"
        if resume and path.exists():
            # drop rows written after the checkpoint: they will be produced again
            with open(path, newline="") as f:
                rows = list(csv.reader(f))
            keep = rows[: 1 + self.rows]
            text = "".join(",".join(r) + "\n" for r in keep)
            atomic_write(path, text)
        else:
            atomic_write(path, ",".join(self.columns) + "\n")
        self._metrics_file = open(path, "a", newline="")  # noqa: SIM115 (closed in train)
        self._metrics_csv = csv.DictWriter(self._metrics_file, self.columns,
                                           extrasaction="ignore")

    @property
    def columns(self) -> list[str]:
        """``COLUMNS`` and the losses the auxiliary losses report (their ``metric_keys``)."""
        aux_losses = getattr(self, "aux_losses", [])  # none for a scripted policy
        extra = [k for aux in aux_losses for k in getattr(aux, "metric_keys", ())]
        return COLUMNS + [k for k in extra if k not in COLUMNS]

    def _write_row(self, row: dict) -> None:
        self._metrics_csv.writerow({k: _fmt(row.get(k)) for k in self.columns})
        self._metrics_file.flush()
        self.rows += 1
        if self.logger is not None:
            for k, v in row.items():
                if k != "frames" and v is not None and not (isinstance(v, float) and math.isnan(v)):
                    self.logger.log_scalar(k, float(v), step=int(row["frames"]))

    def _make_logger(self):
        cfg = self.cfg
        name = self.run_dir.name
        if cfg.logger.backend == "wandb":
            from torchrl.record.loggers import WandbLogger

            logger = WandbLogger(
                exp_name=name, offline=not cfg.logger.online, save_dir=str(self.run_dir),
                project=cfg.logger.project, id=name, resume="allow",
            )
        else:
            from torchrl.record.loggers import CSVLogger

            logger = CSVLogger(exp_name=name, log_dir=str(self.run_dir / "logs"))
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
        return logger

    # -- the loop -------------------------------------------------------------------------------
    def train(self, resume: bool = False) -> dict:
        assert self.run_dir is not None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            self.load_checkpoint()
        self.logger = self._make_logger()
        self._open_metrics(resume)
        try:
            if self.learn:
                self._train_loop()
            summary = self.finish()
        finally:
            self._metrics_file.close()
            experiment = getattr(self.logger, "experiment", None)
            if self.cfg.logger.backend == "wandb" and hasattr(experiment, "finish"):
                experiment.finish()
        return summary

    def _train_loop(self):
        cfg, t = self.cfg, self.cfg.trainer
        total = int(t.total_frames)
        remaining = total - self.frames
        if remaining <= 0:
            return
        fpb = int(t.frames_per_batch)
        collector = Collector(
            self.env, self.explore, frames_per_batch=fpb,
            total_frames=math.ceil(remaining / fpb) * fpb,
            init_random_frames=max(0, int(t.init_random_frames) - self.frames) or None,
            auto_register_policy_transforms=False,
        )
        bar = None
        if t.progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=self.frames, unit="fr", dynamic_ncols=True,
                       desc=cfg.recipe)
        every_log, every_eval = int(cfg.logger.every_frames), int(cfg.eval.every_frames)
        every_ckpt = int(cfg.checkpoint.every_frames)
        window = _Window()
        t0 = time.perf_counter()
        wall0 = self.wall_time
        last_log = (self.frames, time.perf_counter(), self.updates)
        try:
            for batch in collector:
                done = batch.get(("next", "done")).squeeze(-1)
                if done.any():
                    nxt = batch["next"]
                    window.add(nxt["success_rate"][done], nxt["collision_rate"][done],
                               nxt["episode_reward"][done])
                    self.episodes += int(done.sum())
                self.buffer.extend(batch)
                before = self.frames
                self.frames += batch.numel()
                if len(self.buffer) >= max(int(t.learning_starts), int(t.batch_size)):
                    for td in self.buffer.sample_many(int(t.updates_per_batch)):
                        window.losses(self.update(td))
                self.wall_time = wall0 + time.perf_counter() - t0
                def crossed(k, before=before):
                    return k > 0 and self.frames // k > before // k
                final = self.frames >= total or (
                    bool(t.max_wall_time_s) and self.wall_time >= float(t.max_wall_time_s))
                do_eval = crossed(every_eval) or final
                do_ckpt = crossed(every_ckpt) or final
                if crossed(every_log) or do_eval or do_ckpt:
                    now = time.perf_counter()
                    dt = max(now - last_log[1], 1e-9)
                    row = {
                        "frames": self.frames, "episodes": self.episodes,
                        "updates": self.updates, "wall_time": self.wall_time,
                        "fps": (self.frames - last_log[0]) / dt,
                        "ups": (self.updates - last_log[2]) / dt,
                        **window.pop(),
                    }
                    if do_eval:
                        ev = evaluate(self.actor, cfg, env=self._eval_env())
                        row.update(eval_success_rate=ev["success_rate"],
                                   eval_collision_rate=ev["collision_rate"],
                                   eval_test_reward=ev["test_reward"])
                        self.last_eval = ev
                    self._write_row(row)
                    last_log = (self.frames, time.perf_counter(), self.updates)
                    if bar is not None:
                        bar.set_postfix(ep=self.episodes, succ=_short(row["train_success_rate"]),
                                        fps=f"{row['fps']:.0f}", ups=f"{row['ups']:.0f}")
                    if do_ckpt:
                        self.save_checkpoint()
                if bar is not None:
                    bar.update(self.frames - before)
                if final:
                    break
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()

    def _eval_env(self):
        if getattr(self, "_eval_env_obj", None) is None:
            n = min(int(self.cfg.eval.episodes), int(self.cfg.eval.num_envs))
            self._eval_env_obj = make_env(self.cfg, n, seed=int(self.cfg.eval.seed))
        return self._eval_env_obj

    def finish(self) -> dict:
        ev = getattr(self, "last_eval", None)
        if ev is None:
            ev = evaluate(self.actor, self.cfg, env=self._eval_env())
        if not self.learn:
            self.save_checkpoint()
        summary = {
            "recipe": self.cfg.recipe, "seed": int(self.cfg.seed), **ev,
            "frames": self.frames, "updates": self.updates, "episodes_trained": self.episodes,
            "wall_time_s": self.wall_time, "run_dir": str(self.run_dir),
        }
        atomic_write(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        return summary


class _Window:
    """Training-episode outcomes and losses since the last metrics row."""

    def __init__(self):
        self.s, self.c, self.r, self.la, self.lc = [], [], [], [], []
        self.aux = {}  # the auxiliary losses' outputs (e.g. the representation losses)

    def add(self, s, c, r):
        self.s.append(s.flatten())
        self.c.append(c.flatten())
        self.r.append(r.flatten())

    def losses(self, out):
        self.lc.append(out["loss_critic"])
        if "loss_actor" in out:
            self.la.append(out["loss_actor"])
        for k, v in out.items():
            if k not in ("loss_critic", "loss_actor"):
                self.aux.setdefault(k, []).append(v)

    def pop(self) -> dict:
        m = lambda xs: torch.stack(xs).float().mean().item() if xs else None
        c = lambda xs: torch.cat(xs).float().mean().item() if xs else None
        out = {"train_success_rate": c(self.s), "train_collision_rate": c(self.c),
               "train_reward": c(self.r), "loss_actor": m(self.la), "loss_critic": m(self.lc),
               **{k: m(v) for k, v in self.aux.items()}}
        self.__init__()
        return out


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _short(v):
    return "-" if v is None else f"{v:.2f}"


def new_run_dir(cfg) -> Path:
    root = Path(cfg.run.root) / cfg.recipe
    rid = cfg.run.id or time.strftime("%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    path = root / rid
    k = 1
    while path.exists():
        path = root / f"{rid}-{k}"
        k += 1
    return path


def start_run(cfg) -> Trainer:
    """Build everything (so bad input fails before anything is written), then the run dir."""
    trainer = Trainer(cfg)
    trainer.run_dir = new_run_dir(cfg)
    trainer.run_dir.mkdir(parents=True)
    atomic_write(trainer.run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
    return trainer


def resume_run(run_dir: Path, overrides=()) -> Trainer:
    from emfac.recipes import load_run_config

    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir, overrides)
    if not (run_dir / "checkpoints" / "last.pt").exists():
        raise RecipeError(f"{run_dir}: no checkpoints/last.pt to resume from")
    trainer = Trainer(cfg, run_dir)
    if overrides:
        atomic_write(run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
    return trainer

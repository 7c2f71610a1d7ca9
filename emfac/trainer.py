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
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate

from emfac.envs import env_entry, env_info, make_env
from emfac.errors import CheckpointError, CheckpointMismatch, RecipeError
from emfac.evaluate import evaluate, outcome_keys
from emfac.modules.critics import make_qvalue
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


def atomic_torch_save(obj, path: Path, keep: Path | None = None) -> None:
    """Write ``path`` atomically; with ``keep``, the file it replaces is moved there first."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    if keep is not None and path.exists():
        os.replace(path, keep)
    os.replace(tmp, path)


class Interrupted(Exception):
    """Training stopped on SIGINT/SIGTERM after writing a checkpoint."""

    def __init__(self, frames: int, run_dir: Path):
        super().__init__(f"interrupted at {frames} frames")
        self.frames, self.run_dir = frames, run_dir


def warn(msg: str) -> None:
    print(f"emfac: warning: {msg}", file=sys.stderr)


def _reason(e: BaseException) -> str:
    text = (str(e).strip().splitlines() or [type(e).__name__])[0]
    return text if len(text) <= 120 else text[:117] + "..."


CHECKPOINT_FIELDS = ("frames", "episodes", "updates", "rows", "wall_time", "torch_rng", "actor")


def read_checkpoint(ckpt_dir: Path, doing: str = "resuming from") -> tuple[dict, Path]:
    """``last.pt``, or the previous checkpoint ``prev.pt`` when ``last.pt`` is unusable.

    Says in one line which file was unusable and which one is used; raises
    ``CheckpointError`` when neither can be read.
    """
    ckpt_dir = Path(ckpt_dir)
    problems = []
    for name in ("last.pt", "prev.pt"):
        path = ckpt_dir / name
        if not path.exists():
            if name == "last.pt":
                problems.append(f"{path} is missing")
            continue
        try:
            sd = torch.load(path, weights_only=True)
            missing = [k for k in CHECKPOINT_FIELDS if k not in sd]
            if missing:
                raise ValueError(f"no {', '.join(missing)}")
        except Exception as e:  # noqa: BLE001 (truncated zip, garbage, a foreign pickle...)
            problems.append(f"{path} is corrupt ({_reason(e)})")
            continue
        if problems:
            warn(f"{problems[0]}; {doing} the previous checkpoint {path} "
                 f"({int(sd['frames'])} frames)")
        return sd, path
    if not any((ckpt_dir / n).exists() for n in ("last.pt", "prev.pt")):
        raise CheckpointError(f"{ckpt_dir}: no checkpoint (last.pt or prev.pt)")
    raise CheckpointError("; ".join(problems) + "; no usable checkpoint is left")


# -- actor update rules -------------------------------------------------------------------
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
        # set by a signal handler (stop_on_signals): checked between updates, so the update
        # in progress finishes, a checkpoint is written and train() raises Interrupted
        self.stop_requested = False
        self.signals_received = 0
        # last.pt is moved to prev.pt on the next save only if it is known to be good
        self._last_is_good = False
        self._loaded = None  # (state, path) read by resume_run, used by load_checkpoint
        self.reference = None  # the rule-based defence on the same games (reference_eval)
        self.env = make_env(cfg, int(cfg.env.num_envs), seed=int(cfg.seed))
        self.info = env_info(self.env)
        self.outcomes = outcome_keys(self.env)  # the episode outcomes this env reports
        self.actor = ACTORS.get_or_raise(cfg.algo.actor)(self.info, cfg)
        self.learn = bool(cfg.algo.learn)
        if self.learn:
            self._build_learner()

    # -- construction -----------------------------------------------------------------------
    def _build_learner(self):
        cfg, info = self.cfg, self.info
        # an imitation loss has no critic: none is built (its initialisation would draw from
        # the torch RNG that the exploration noise draws from next)
        self.qvalue = make_qvalue(info, cfg) if cfg.algo.loss != "imitation" else None
        self.loss = LOSSES.get_or_raise(cfg.algo.loss)(
            self.actor, self.qvalue, info["action_spec"], cfg)
        critic = self.loss.value_loss is not None  # an imitation loss has no critic
        self.target_updater = (SoftUpdate(self.loss.module, tau=float(cfg.trainer.tau))
                               if critic else None)
        self.actor_opt = make_optimizer(self.loss.actor_params, cfg.trainer.actor_lr)
        self.critic_opt = (make_optimizer(self.loss.critic_params, cfg.trainer.critic_lr)
                           if critic else None)
        self.actor_update = ACTOR_UPDATES.get_or_raise(cfg.algo.actor_update)(self)
        steps_per_batch = cfg.trainer.frames_per_batch // cfg.env.num_envs
        self.buffer = ObsOnceReplay(
            cfg.trainer.buffer_size, cfg.trainer.batch_size, steps_per_batch, info["n_agents"],
            store_acting=bool(cfg.algo.mask_done_agents), extra_keys=self.loss.replay_keys)
        self.aux_losses = [AUX_LOSSES.get_or_raise(n)(self) for n in cfg.algo.aux_losses]
        sigma = float(cfg.algo.exploration_noise)
        self.noise = AdditiveGaussianModule(
            spec=info["action_spec"], sigma_init=sigma, sigma_end=sigma,
            annealing_num_steps=1, action_key=("defenders", "action"),
        )
        labeler = [self.loss.labeler] if self.loss.labeler is not None else []
        self.explore = TensorDictSequential(*labeler, self.actor, self.noise)

    def clip(self, params):
        if self.cfg.trainer.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(params, float(self.cfg.trainer.max_grad_norm))

    # -- one gradient update ------------------------------------------------------------------
    def update(self, td=None) -> dict:
        if td is None:
            td = self.buffer.sample()
        if self.critic_opt is None:  # no critic: the actor's loss is the whole update
            self.updates += 1
            return {"loss_actor": self.actor_update(td)}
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
                critic_opt=self.critic_opt.state_dict() if self.critic_opt is not None else {},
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
        # the replaced last.pt stays as prev.pt: a damaged last.pt still leaves a checkpoint
        keep = self.ckpt_dir / "prev.pt" if self._last_is_good else None
        atomic_torch_save(self.state_dict(), self.ckpt_dir / "last.pt", keep=keep)
        self._last_is_good = True
        for hook in self.hooks["checkpoint"]:
            hook(self)

    def load_checkpoint(self, path: Path | None = None) -> None:
        if path is not None:
            path = Path(path)
            sd = torch.load(path, weights_only=True)
        elif self._loaded is not None:
            sd, path = self._loaded
        else:
            sd, path = read_checkpoint(self.ckpt_dir)
        self._loaded = None
        self._last_is_good = path.name == "last.pt"
        self.frames, self.episodes = sd["frames"], sd["episodes"]
        self.updates, self.rows, self.wall_time = sd["updates"], sd["rows"], sd["wall_time"]
        torch.set_rng_state(sd["torch_rng"])
        try:
            self.actor.load_state_dict(sd["actor"])
            if self.learn:
                self.loss.module.load_state_dict(sd["loss"])
        except RuntimeError as e:
            raise CheckpointMismatch(
                f"checkpoint {path} does not fit the networks of {self.cfg.recipe!r} (saved by "
                f"another recipe or an older version of emfac?): {str(e).splitlines()[0]}"
            ) from e
        if self.learn:
            self.actor_opt.load_state_dict(sd["actor_opt"])
            if self.critic_opt is not None:
                self.critic_opt.load_state_dict(sd["critic_opt"])
            self.noise.load_state_dict(sd["noise"])
            for aux, state in zip(self.aux_losses, sd.get("aux_losses", [])):
                aux.load_state_dict(state)
            if self.cfg.checkpoint.save_buffer:
                self._load_buffer(path.parent / "buffer.pt")
        # the games go on from a fresh, differently seeded reset
        self.env.set_seed(int(self.cfg.seed) + 7919 * (self.frames + 1))

    def _load_buffer(self, bpath: Path) -> None:
        """A missing, stale or unreadable buffer file only means an empty buffer that refills."""
        refill = "the replay buffer starts empty and refills"
        if not bpath.exists():
            warn(f"{bpath} is missing; {refill}")
            return
        try:
            b = torch.load(bpath, weights_only=True)
            frames = int(b["frames"])
        except Exception as e:  # noqa: BLE001 (any unreadable file means the same)
            warn(f"{bpath} is corrupt ({_reason(e)}); {refill}")
            return
        if frames != self.frames:
            warn(f"{bpath} was saved at {frames} frames, not with the checkpoint's "
                 f"{self.frames}; {refill}")
            return
        try:
            self.buffer.load_state_dict(b["buffer"])
        except Exception as e:  # noqa: BLE001 (readable but not a buffer of these shapes)
            self.buffer.clear()
            warn(f"{bpath} is corrupt ({_reason(e)}); {refill}")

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
        bar = _Progress(self, total) if t.progress else None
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
                    window.add(batch["next"], done, self.outcomes)
                    self.episodes += int(done.sum())
                self.buffer.extend(batch)
                before = self.frames
                self.frames += batch.numel()
                learning = len(self.buffer) >= max(int(t.learning_starts), int(t.batch_size))
                if learning:
                    for td in self.buffer.sample_many(int(t.updates_per_batch)):
                        window.losses(self.update(td))
                        if self.stop_requested:
                            break
                self.wall_time = wall0 + time.perf_counter() - t0
                def crossed(k, before=before):
                    return k > 0 and self.frames // k > before // k
                final = self.frames >= total or (
                    bool(t.max_wall_time_s) and self.wall_time >= float(t.max_wall_time_s))
                do_eval = crossed(every_eval) or final
                do_ckpt = crossed(every_ckpt) or final
                # a row that falls due is written even when stopping: the resumed run goes
                # on from these frames and would never write it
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
                        row.update(eval_success_rate=ev.get("success_rate"),
                                   eval_collision_rate=ev.get("collision_rate"),
                                   eval_test_reward=ev["test_reward"])
                        self.last_eval = ev
                        if bar is not None:
                            bar.evaluated(ev, self.reference_eval())
                    self._write_row(row)
                    last_log = (self.frames, time.perf_counter(), self.updates)
                    if bar is not None:
                        bar.row(row)
                    if do_ckpt:
                        self.save_checkpoint()
                if bar is not None:
                    bar.advance(self.frames - before, learning)
                if final:
                    break
                if self.stop_requested:
                    if not do_ckpt:
                        self.save_checkpoint()
                    raise Interrupted(self.frames, self.run_dir)
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()

    def reference_eval(self) -> dict | None:
        """The rule-based defence evaluated on the same games, once per process.

        None where the environment has no rule-based policy. The torch RNG is left as it was,
        so a run trains the same with or without this reference.
        """
        if env_entry(self.cfg).rule_based is None:
            return None
        if self.reference is None and self.cfg.algo.actor != "rule_based":
            try:
                with torch.random.fork_rng(devices=[]):
                    env = self._eval_env()
                    policy = ACTORS.get_or_raise("rule_based")(env_info(env), self.cfg)
                    self.reference = evaluate(policy, self.cfg, env=env)
            except Exception:  # noqa: BLE001 (another game, without the scripted defence)
                self.reference = {}
        return self.reference or None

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


# the training-episode outcomes in metrics.csv, from the env's outcome fields at each end
TRAIN_COLUMNS = {"success_rate": "train_success_rate", "collision_rate": "train_collision_rate",
                 "episode_reward": "train_reward"}


class _Window:
    """Training-episode outcomes and losses since the last metrics row."""

    def __init__(self):
        self.outcomes = {k: [] for k in TRAIN_COLUMNS}  # an env without one leaves it empty
        self.la, self.lc = [], []
        self.aux = {}  # the auxiliary losses' outputs (e.g. the representation losses)

    def add(self, nxt, done, keys):
        """The outcome fields ``keys`` of ``nxt`` (batch ``(E, T)``) where ``done``."""
        for k in TRAIN_COLUMNS:
            if k in keys:
                self.outcomes[k].append(nxt[k][done].flatten())

    def losses(self, out):
        if "loss_critic" in out:  # not for a learner without a critic
            self.lc.append(out["loss_critic"])
        if "loss_actor" in out:
            self.la.append(out["loss_actor"])
        for k, v in out.items():
            if k not in ("loss_critic", "loss_actor"):
                self.aux.setdefault(k, []).append(v)

    def pop(self) -> dict:
        m = lambda xs: torch.stack(xs).float().mean().item() if xs else None
        c = lambda xs: torch.cat(xs).float().mean().item() if xs else None
        out = {**{col: c(self.outcomes[k]) for k, col in TRAIN_COLUMNS.items()},
               "loss_actor": m(self.la), "loss_critic": m(self.lc),
               **{k: m(v) for k, v in self.aux.items()}}
        self.__init__()
        return out


class _Progress:
    """The run's tqdm bar: the latest evaluation beside the rule-based defence, the training
    success, the rates, and the end time from the rate measured since learning began (the
    random-action warm-up collects several times faster than training, so an ETA that
    includes it is far too short)."""

    def __init__(self, trainer, total: int):
        from tqdm import tqdm

        self.t, self.total = trainer, total
        self.bar = tqdm(
            total=total, initial=trainer.frames, unit="fr", dynamic_ncols=True,
            desc=trainer.cfg.recipe, file=sys.stderr,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} fr "
                       "[{elapsed}{postfix}]",
        )
        self.warm = None  # (frames, time) once the first batch with updates is done
        self.fields = {"eval": "-", "train": "-", "rate": "", "eta": "warming up"}

    def evaluated(self, ev: dict, ref: dict | None) -> None:
        head = f"eval at {self.t.frames} frames ({_duration(self.t.wall_time)}): "
        if "success_rate" not in ev:  # another environment: its return is the measure
            self.fields["eval"] = f"return {ev['test_reward']:.1f}"
            self.bar.write(head + f"return {ev['test_reward']:.2f} "
                           f"(+- {ev['test_reward_std']:.2f})", file=sys.stderr)
            return
        self.fields["eval"] = f"{ev['success_rate']:.2f}" + (
            f" (rule-based {ref['success_rate']:.2f})" if ref else "")
        line = (head +
                f"success {ev['success_rate']:.3f}, collisions {ev['collision_rate']:.4f}, "
                f"reward {ev['test_reward']:.2f}")
        if ref:
            line += (f"; rule-based defence {ref['success_rate']:.3f}, "
                     f"{ref['collision_rate']:.4f}, {ref['test_reward']:.2f}")
        self.bar.write(line, file=sys.stderr)

    def row(self, row: dict) -> None:
        key = "success_rate" if "success_rate" in self.t.outcomes else "episode_reward"
        self.fields["train"] = _short(row[TRAIN_COLUMNS[key]])
        self.fields["rate"] = f"{row['fps']:.0f} fr/s {row['ups']:.0f} up/s"

    def advance(self, n: int, learning: bool) -> None:
        self.bar.update(n)
        now, frames = time.perf_counter(), self.t.frames
        if learning and self.warm is None:
            self.warm = (frames, now)
        elif self.warm is not None and frames > self.warm[0]:
            left = (self.total - frames) * (now - self.warm[1]) / (frames - self.warm[0])
            limit = self.t.cfg.trainer.max_wall_time_s
            if limit:
                left = min(left, max(0.0, float(limit) - self.t.wall_time))
            end = time.strftime("%H:%M", time.localtime(time.time() + left))
            self.fields["eta"] = f"{_duration(left)} left, ends {end}"
        f = self.fields
        self.bar.set_postfix_str(f"eval {f['eval']} | train {f['train']} | {f['rate']} | "
                                 f"{f['eta']}", refresh=False)

    def close(self) -> None:
        self.bar.close()


def _duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def summary_text(summary: dict, reference: dict | None = None) -> str:
    """The few lines a person reads at the end of ``emfac train`` (summary.json has it all)."""
    run = summary["run_dir"]
    if "success_rate" in summary:
        result = (f"  evaluation, {summary['episodes']} games: success "
                  f"{summary['success_rate']:.3f}, collisions {summary['collision_rate']:.4f}, "
                  f"reward {summary['test_reward']:.2f}")
    else:  # another environment: the mean episode return
        result = (f"  evaluation, {summary['episodes']} episodes: return "
                  f"{summary['test_reward']:.2f} (+- {summary['test_reward_std']:.2f})")
    lines = [
        (f"{summary['recipe']} (seed {summary['seed']}): {summary['frames']} frames, "
         f"{summary['updates']} updates, {_duration(summary['wall_time_s'])} of training"),
        result,
    ]
    if reference:
        lines.append(
            f"  rule-based defence, same games: success {reference['success_rate']:.3f}, "
            f"collisions {reference['collision_rate']:.4f}, "
            f"reward {reference['test_reward']:.2f}")
    lines += [
        f"  files:    {run}/ (summary.json, metrics.csv, config.yaml, checkpoints/)",
        f"  evaluate: emfac eval {run} eval.episodes=100",
    ]
    if summary["updates"]:
        lines.append(f"  go on:    emfac train --resume {run} "
                     f"trainer.total_frames={2 * int(summary['frames'])}")
    return "\n".join(lines)


# a closed terminal or a dropped ssh (SIGHUP) stops a run as Ctrl-C and SIGTERM do: with a
# checkpoint, instead of dying in the middle of writing the replay buffer
STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, name))


@contextmanager
def stop_on_signals(trainer: Trainer, abort=None, ignore_after_stop: bool = False):
    """SIGINT/SIGTERM/SIGHUP ask ``trainer`` to stop after the update in progress; a second one
    calls ``abort()`` (default: raise KeyboardInterrupt). Outside the main thread this does
    nothing. ``ignore_after_stop``: once stopped, leave both signals ignored instead of
    restoring the previous handlers (a process about to exit: Python's default handler
    would raise KeyboardInterrupt in whatever finalizer runs at exit, with a traceback).

    An exception raised from a signal handler lands wherever Python happens to be, and in a
    finalizer it is printed and swallowed; a command line tool should pass an ``abort`` that
    ends the process (``os._exit``): every file of a run is replaced atomically or flushed
    row by row, so nothing is left half-written.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        trainer.signals_received += 1
        if trainer.stop_requested:
            if abort is not None:
                abort()
            raise KeyboardInterrupt
        trainer.stop_requested = True

    old = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, h in old.items():
            stopped = ignore_after_stop and trainer.stop_requested
            signal.signal(sig, signal.SIG_IGN if stopped else h)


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
    ckpt_dir = run_dir / "checkpoints"
    if not any((ckpt_dir / n).exists() for n in ("last.pt", "prev.pt")):
        raise RecipeError(f"{run_dir}: no checkpoints/last.pt to resume from")
    loaded = read_checkpoint(ckpt_dir)
    frames = int(loaded[0]["frames"])
    if int(cfg.trainer.total_frames) < frames:
        raise RecipeError(
            f"{run_dir} has already trained {frames} frames: trainer.total_frames="
            f"{cfg.trainer.total_frames} would train none (give more than {frames} to go on)")
    if int(cfg.trainer.total_frames) == frames:
        print(f"emfac: note: {run_dir} has trained its {frames} frames (trainer.total_frames); "
              f"nothing to train, evaluating it again", file=sys.stderr)
    trainer = Trainer(cfg, run_dir)
    trainer._loaded = loaded
    if overrides:
        atomic_write(run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
    return trainer

"""The off-policy trainer: Collector -> ObsOnceReplay -> the recipe's learner.

The trainer knows no algorithm. It builds the recipe's actor (``emfac.registry.ACTORS``) and
learner (``emfac.registry.LEARNERS``, by ``algo.name``), and runs the loop: collect, store,
update, evaluate when due, checkpoint when due. The learner owns everything of the update
(``emfac/learners/``); the run's files, metrics, progress bar and signals have their own
modules.

>>> from emfac.recipes import compose
>>> tiny = ["env.num_envs=2", "trainer.frames_per_batch=16", "trainer.learning_starts=16",
...         "trainer.init_random_frames=16", "trainer.batch_size=8",
...         "trainer.updates_per_batch=2", "trainer.total_frames=32", "trainer.progress=false"]
>>> trainer = Trainer(compose("itd3_2v2", tiny))
>>> with torch.no_grad():
...     trainer.buffer.extend(trainer.env.rollout(8, trainer.explore, break_when_any_done=False))
>>> sorted(trainer.update())
['loss_critic']
>>> sorted(trainer.update())  # TD3's delayed actor step
['loss_actor', 'loss_critic']
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import AdditiveGaussianModule

from emfac.compiled import check_compile
from emfac.envs import env_entry, env_info, make_env
from emfac.errors import CheckpointError, CheckpointMismatch, RecipeError
from emfac.evaluate import evaluate, outcome_keys
from emfac.memory import available_bytes, check_fits, parameter_bytes
from emfac.metrics import COLUMNS, MetricsLog, Window
from emfac.precision import OBS_DTYPES, resolve_precision, update_precision
from emfac.progress import Progress
from emfac.registry import ACTORS, LEARNERS
from emfac.replay import ObsOnceReplay
from emfac.run_files import (
    BufferChunks,
    atomic_torch_save,
    atomic_write,
    has_checkpoint,
    new_run_dir,
    read_checkpoint,
    reason,
    warn,
)
from emfac.signals import Interrupted

# the checkpoint's layout: 2 = the learner's state under "learner" (1: "loss", "actor_opt",
# "critic_opt", "aux_losses", written before the learners owned their state)
CHECKPOINT_FORMAT = 2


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
        # updates of a collected batch that a stop cut short: the resumed run does them first,
        # so a run stopped and resumed makes as many updates as one that was not
        self.updates_owed = 0
        self.rows = 0
        self.wall_time = 0.0
        self.hooks = {"checkpoint": []}  # callables(trainer) run after each checkpoint
        # set by a signal handler (stop_on_signals): checked between updates, so the update
        # in progress finishes, a checkpoint is written and train() raises Interrupted
        self.stop_requested = False
        self.signals_received = 0
        # last.pt is moved to prev.pt on the next save only if it is known to be good
        self._last_is_good = False
        self._chunks: BufferChunks | None = None  # the replay's chunk files, once a run dir is set
        self._loaded = None  # (state, path) read by resume_run, used by load_checkpoint
        self.resumed_at = None  # the frames of the checkpoint resume_run goes on from
        self.reference = None  # the rule-based defence on the same games (reference_eval)
        self.device = torch.device(cfg.trainer.device)
        try:
            self.precision = resolve_precision(str(cfg.trainer.precision), self.device)
            check_compile(cfg.trainer.compile, self.device)
        except ValueError as e:
            raise RecipeError(f"recipe {cfg.recipe!r}: {e}") from None
        # the config written beside the run says what ran (float32 where bfloat16 fell back)
        cfg.trainer.precision = str(self.precision).removeprefix("torch.")
        self.env = make_env(cfg, int(cfg.env.num_envs), seed=int(cfg.seed))
        self.info = env_info(self.env)
        self.outcomes = outcome_keys(self.env)  # the episode outcomes this env reports
        self.learn = bool(cfg.algo.learn)
        self.learner = None
        # built on the device, not moved there: a learner's optimisers hold the parameters
        # they were given, which Module.to would replace inside TorchRL's losses
        with self.device:
            self.actor = ACTORS.get_or_raise(cfg.algo.actor)(self.info, cfg)
            if self.learn:
                self._build_learning()

    def _build_learning(self):
        cfg, info = self.cfg, self.info
        self.learner = LEARNERS.get_or_raise(cfg.algo.name)(info, cfg, self.actor)
        steps_per_batch = cfg.trainer.frames_per_batch // cfg.env.num_envs
        self.buffer = ObsOnceReplay(
            cfg.trainer.buffer_size, cfg.trainer.batch_size, steps_per_batch, info["n_agents"],
            store_acting=self.learner.store_acting, extra_keys=self.learner.replay_keys,
            n_step=cfg.trainer.n_step, gamma=cfg.trainer.gamma,
            keep_one_step=self.learner.needs_one_step, device=self.device,
            obs_dtype=OBS_DTYPES[cfg.trainer.replay_obs_dtype])
        # before the replay's first write allocates its rings
        frame = self.env.fake_tensordict().reshape(-1)[0]
        check_fits(cfg, self.buffer.bytes_at_capacity(frame, self.learner.obs_feature_bytes),
                   parameter_bytes(self.learner) + parameter_bytes(self.actor),
                   available_bytes(self.device))
        self.learner.attach_replay(self.buffer)
        self.noise = self._exploration_noise(info)
        labeler = [self.learner.labeler] if self.learner.labeler is not None else []
        self.explore = TensorDictSequential(*labeler, self.actor, self.noise)

    def _exploration_noise(self, info):
        """TorchRL's Gaussian noise at ``algo.exploration_noise``, or with one scale per
        control variant of the perimeter game (``algo.exploration_noise_by_control``)."""
        cfg, action = self.cfg, ("defenders", "action")
        sigma = float(cfg.algo.exploration_noise)
        by_control = cfg.algo.exploration_noise_by_control
        if not by_control:
            return AdditiveGaussianModule(spec=info["action_spec"], sigma_init=sigma,
                                          sigma_end=sigma, annealing_num_steps=1,
                                          action_key=action)
        from emfac.modules.exploration import PerTypeGaussianNoise, sigma_by_control

        if cfg.env.name != "perimeter_defense":
            raise RecipeError(f"recipe {cfg.recipe!r}: algo.exploration_noise_by_control "
                              f"needs the perimeter game's dynamics types, not env.name="
                              f"{cfg.env.name}")
        try:
            table = sigma_by_control(dict(by_control), sigma)
        except ValueError as e:
            raise RecipeError(f"recipe {cfg.recipe!r}: algo.exploration_noise_by_control: "
                              f"{e}") from None
        return PerTypeGaussianNoise(info["action_spec"], table, action,
                                    ("defenders", "dynamics_type"))

    # -- one gradient update ------------------------------------------------------------------
    def update(self, td=None) -> dict:
        with update_precision(self.precision, self.device):
            return self.learner.update(self.buffer.sample() if td is None else td)

    @property
    def updates(self) -> int:
        """Gradient updates taken: the learner's count (saved with its state), 0 without one."""
        return self.learner.updates if self.learn else 0

    # -- checkpoints ----------------------------------------------------------------------------
    @property
    def ckpt_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    @property
    def buffer_chunks(self) -> BufferChunks:
        if self._chunks is None or self._chunks.dir.parent != self.ckpt_dir:
            self._chunks = BufferChunks(self.ckpt_dir)
        return self._chunks

    def state_dict(self) -> dict:
        sd = {
            "format": CHECKPOINT_FORMAT,
            "frames": self.frames, "episodes": self.episodes, "updates": self.updates,
            "updates_owed": self.updates_owed, "rows": self.rows, "wall_time": self.wall_time,
            "torch_rng": torch.get_rng_state(),
            "actor": self.actor.state_dict(),
        }
        if self.learn:
            sd.update(learner=self.learner.state_dict(), noise=self.noise.state_dict())
        return sd

    def save_checkpoint(self, stopping: bool = False) -> None:
        """``stopping``: a signal stops the run, which writes the buffer under
        ``checkpoint.save_buffer=stop`` too."""
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        save_buffer = self.cfg.checkpoint.save_buffer
        if self.learn and (save_buffer is True or (save_buffer == "stop" and stopping)):
            # written first: last.pt only ever points at complete chunks
            self.buffer_chunks.save(self.buffer, self.frames)
            (self.ckpt_dir / "buffer.pt").unlink(missing_ok=True)  # a whole one, now in chunks
        # the replaced last.pt stays as prev.pt: a damaged last.pt still leaves a checkpoint
        keep = self.ckpt_dir / "prev.pt" if self._last_is_good else None
        atomic_torch_save(self.state_dict(), self.ckpt_dir / "last.pt", keep=keep)
        self._last_is_good = True
        for hook in self.hooks["checkpoint"]:
            hook(self)

    def load_checkpoint(self, path: Path | None = None) -> None:
        if path is not None:
            path = Path(path)
            sd = torch.load(path, weights_only=True, map_location="cpu")
        elif self._loaded is not None:
            sd, path = self._loaded
        else:
            sd, path = read_checkpoint(self.ckpt_dir)
        self._loaded = None
        if self.learn and "learner" not in sd:
            raise CheckpointMismatch(
                f"checkpoint {path} has format {sd.get('format', 1)}: written by an emfac "
                f"whose trainer held the learner's state; this one reads format "
                f"{CHECKPOINT_FORMAT}. Its actor still evaluates and exports "
                f"(emfac eval, emfac export); to train further, train it again")
        self._last_is_good = path.name == "last.pt"
        self.frames, self.episodes = sd["frames"], sd["episodes"]
        self.rows, self.wall_time = sd["rows"], sd["wall_time"]
        self.updates_owed = int(sd.get("updates_owed", 0))  # checkpoints before the key: 0
        torch.set_rng_state(sd["torch_rng"])
        try:
            self.actor.load_state_dict(sd["actor"])
            if self.learn:
                self.learner.load_state_dict(sd["learner"])
        except RuntimeError as e:
            raise CheckpointMismatch(
                f"checkpoint {path} does not fit the networks of {self.cfg.recipe!r} (saved by "
                f"another recipe or an older version of emfac?): {str(e).splitlines()[0]}"
            ) from e
        if self.learn:
            self.noise.load_state_dict(sd["noise"])
            if self.cfg.checkpoint.save_buffer:
                self._load_buffer()
        # the games go on from a fresh, differently seeded reset
        self.env.set_seed(int(self.cfg.seed) + 7919 * (self.frames + 1))

    def _load_buffer(self) -> None:
        """The replay of the checkpoint: its chunks (``BufferChunks``), or a ``buffer.pt``
        that holds it whole (written before the chunks). Missing, stale or unreadable, it
        only means an empty buffer that refills."""
        refill = "the replay buffer starts empty and refills"
        bpath = self.ckpt_dir / "buffer.pt"
        if self.buffer_chunks.files() or not bpath.exists():
            why = self.buffer_chunks.load(self.buffer, self.frames)
            if why is not None:
                warn(f"{why}; {refill}")
            return
        try:
            b = torch.load(bpath, weights_only=True, map_location=self.device)
            frames = int(b["frames"])
        except Exception as e:  # noqa: BLE001 (any unreadable file means the same)
            warn(f"{bpath} is corrupt ({reason(e)}); {refill}")
            return
        if frames != self.frames:
            warn(f"{bpath} was saved at {frames} frames, not with the checkpoint's "
                 f"{self.frames}; {refill}")
            return
        try:
            self.buffer.load_state_dict(b["buffer"])
        except Exception as e:  # noqa: BLE001 (readable but not a buffer of these shapes)
            self.buffer.clear()
            warn(f"{bpath} is corrupt ({reason(e)}); {refill}")
            return

    @property
    def columns(self) -> list[str]:
        """``COLUMNS`` and the learner's own metrics (its ``metric_keys``)."""
        extra = list(self.learner.metric_keys) if self.learner is not None else []
        return COLUMNS + [k for k in extra if k not in COLUMNS]

    # -- the loop -------------------------------------------------------------------------------
    def train(self, resume: bool = False) -> dict:
        assert self.run_dir is not None
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            self.load_checkpoint()
        self.metrics = MetricsLog(self.cfg, self.run_dir, self.columns,
                                  self.rows if resume else None)
        try:
            if self.learn:
                self._train_loop()
            summary = self.finish()
        finally:
            self.metrics.close()
        return summary

    def _train_loop(self):
        t = self.cfg.trainer
        total = int(t.total_frames)
        if total <= self.frames:
            return
        collector = self._collector(total - self.frames)
        bar = Progress(self, total) if t.progress else None
        window = Window()
        t0, wall0 = time.perf_counter(), self.wall_time
        self._last_row = (self.frames, time.perf_counter(), self.updates)
        try:
            for batch in collector:
                self._store(batch, window)
                before = self.frames
                self.frames += batch.numel()
                learning = len(self.buffer) >= max(int(t.learning_starts), int(t.batch_size))
                if learning:
                    due = int(t.updates_per_batch) + self.updates_owed
                    done = 0
                    for td in self.buffer.sample_many(due):
                        window.losses(self.update(td))
                        done += 1
                        if self.stop_requested:
                            break
                    self.updates_owed = due - done
                self.wall_time = wall0 + time.perf_counter() - t0
                final = self.frames >= total or (
                    bool(t.max_wall_time_s) and self.wall_time >= float(t.max_wall_time_s))
                log, evaluate_now, checkpoint = self._due(before, final)
                # a row that falls due is written even when stopping: the resumed run goes
                # on from these frames and would never write it
                if log:
                    self._write_row(window, evaluate_now, bar)
                if checkpoint:
                    self.save_checkpoint(stopping=self.stop_requested)
                if bar is not None:
                    bar.advance(self.frames - before, learning)
                if final:
                    break
                if self.stop_requested:
                    if not checkpoint:
                        self.save_checkpoint(stopping=True)
                    raise Interrupted(self.frames, self.run_dir)
        finally:
            collector.shutdown()
            if bar is not None:
                bar.close()

    def _collector(self, remaining: int) -> Collector:
        t = self.cfg.trainer
        fpb = int(t.frames_per_batch)
        return Collector(
            self.env, self.explore, frames_per_batch=fpb,
            total_frames=math.ceil(remaining / fpb) * fpb,
            init_random_frames=max(0, int(t.init_random_frames) - self.frames) or None,
            auto_register_policy_transforms=False, device=self.device,
        )

    def _store(self, batch, window: Window) -> None:
        """The batch into the replay; its finished episodes' outcomes into ``window``."""
        done = batch.get(("next", "done")).squeeze(-1)
        if done.any():
            window.add(batch["next"], done, self.outcomes)
            self.episodes += int(done.sum())
        self.buffer.extend(batch)

    def _due(self, before: int, final: bool) -> tuple[bool, bool, bool]:
        """(metrics row, evaluation, checkpoint) due after going from ``before`` frames to
        ``self.frames``: each every so many frames (crossing a multiple) and all at the end."""
        cfg = self.cfg

        def crossed(k: int) -> bool:
            return k > 0 and self.frames // k > before // k

        do_eval = crossed(int(cfg.eval.every_frames)) or final
        do_ckpt = crossed(int(cfg.checkpoint.every_frames)) or final
        return crossed(int(cfg.logger.every_frames)) or do_eval or do_ckpt, do_eval, do_ckpt

    def _write_row(self, window: Window, do_eval: bool, bar) -> None:
        now = time.perf_counter()
        frames0, time0, updates0 = self._last_row
        dt = max(now - time0, 1e-9)
        row = {"frames": self.frames, "episodes": self.episodes, "updates": self.updates,
               "wall_time": self.wall_time, "fps": (self.frames - frames0) / dt,
               "ups": (self.updates - updates0) / dt, **window.pop()}
        if do_eval:
            ev = evaluate(self.actor, self.cfg, env=self._eval_env())
            row.update(eval_success_rate=ev.get("success_rate"),
                       eval_collision_rate=ev.get("collision_rate"),
                       eval_test_reward=ev["test_reward"])
            self.last_eval = ev
            if bar is not None:
                bar.evaluated(ev, self.reference_eval())
        self.metrics.write(row)
        self.rows += 1
        self._last_row = (self.frames, time.perf_counter(), self.updates)
        if bar is not None:
            bar.row(row)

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
    if not has_checkpoint(ckpt_dir):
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
    trainer.resumed_at = frames
    if overrides:
        atomic_write(run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
    return trainer


__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "Interrupted", "Trainer", "resume_run",
           "start_run"]

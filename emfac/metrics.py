"""The run's metrics: one ``metrics.csv`` row per ``logger.every_frames`` frames (and per
evaluation and checkpoint), mirrored to a TorchRL logger (CSV or offline wandb)."""
from __future__ import annotations

import csv
import math

import torch
from omegaconf import OmegaConf

from emfac.run_files import atomic_write

COLUMNS = [
    "frames", "episodes", "updates", "wall_time", "fps", "ups",
    "train_success_rate", "train_collision_rate", "train_reward", "loss_actor", "loss_critic",
    "eval_success_rate", "eval_collision_rate", "eval_test_reward",
]


# the training-episode outcomes in metrics.csv, from the env's outcome fields at each end
TRAIN_COLUMNS = {"success_rate": "train_success_rate", "collision_rate": "train_collision_rate",
                 "episode_reward": "train_reward"}


class Window:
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


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class MetricsLog:
    """``run_dir/metrics.csv`` with ``columns``, and the recipe's TorchRL logger.

    ``resume_rows``: the rows written before the checkpoint the run resumes from; the rows
    after it are dropped (the resumed run writes them again). ``None`` starts a new file.
    """

    def __init__(self, cfg, run_dir, columns: list[str], resume_rows: int | None = None):
        self.columns = columns
        path = run_dir / "metrics.csv"
        if resume_rows is not None and path.exists():
            with open(path, newline="") as f:
                rows = list(csv.reader(f))
            atomic_write(path, "".join(",".join(r) + "\n" for r in rows[: 1 + resume_rows]))
        else:
            atomic_write(path, ",".join(columns) + "\n")
        self.file = open(path, "a", newline="")  # noqa: SIM115 (closed in close())
        self.csv = csv.DictWriter(self.file, columns, extrasaction="ignore")
        self.backend = cfg.logger.backend
        self.logger = make_logger(cfg, run_dir)

    def write(self, row: dict) -> None:
        self.csv.writerow({k: _fmt(row.get(k)) for k in self.columns})
        self.file.flush()
        for k, v in row.items():
            if k != "frames" and v is not None and not (isinstance(v, float) and math.isnan(v)):
                self.logger.log_scalar(k, float(v), step=int(row["frames"]))

    def close(self) -> None:
        self.file.close()
        experiment = getattr(self.logger, "experiment", None)
        if self.backend == "wandb" and hasattr(experiment, "finish"):
            experiment.finish()


def make_logger(cfg, run_dir):
    """TorchRL's CSVLogger under ``run_dir/logs``, or its WandbLogger (offline unless
    ``logger.online``), with the configuration as hyperparameters."""
    name = run_dir.name
    if cfg.logger.backend == "wandb":
        from torchrl.record.loggers import WandbLogger

        logger = WandbLogger(
            exp_name=name, offline=not cfg.logger.online, save_dir=str(run_dir),
            project=cfg.logger.project, id=name, resume="allow",
        )
    else:
        from torchrl.record.loggers import CSVLogger

        logger = CSVLogger(exp_name=name, log_dir=str(run_dir / "logs"))
    logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    return logger

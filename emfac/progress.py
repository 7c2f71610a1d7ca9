"""What a person sees of a run: the progress bar and the summary printed at the end."""
from __future__ import annotations

import sys
import time

from emfac.metrics import TRAIN_COLUMNS


class Progress:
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


def _short(v):
    return "-" if v is None else f"{v:.2f}"

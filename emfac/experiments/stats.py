"""rliable's statistics over seeds (Agarwal et al., 2021), reproducible per group: the IQM with
its stratified-bootstrap interval and the probability of improvement."""
from __future__ import annotations

import warnings
import zlib

import numpy as np


def _per_distinct_resample(fn):
    """``fn`` evaluated once per distinct bootstrap resample.

    Both statistics are the same for any order of the runs within a task, so each resample
    is put in one order (sorted per column) and its value kept. A thousand draws of three runs
    hold at most ten distinct resamples, so this saves most of the report's time and changes
    no number: ``fn`` sees the same values, in one order."""
    seen: dict[bytes, object] = {}

    def call(*arrays):
        canon = [np.sort(np.asarray(a), axis=0) for a in arrays]
        key = b"|".join(f"{c.shape}".encode() + c.tobytes() for c in canon)
        if key not in seen:
            seen[key] = fn(*canon)
        return seen[key]

    return call


MIN_RUNS = 3  # runs a side for P(X > Y) and its verdict


class Stats:
    """rliable's interval estimates with one seeded generator per named group."""

    def __init__(self, reps: int):
        from emfac.extras import require

        library = require("rliable.library", "the results report's statistics")
        self.reps, self.library = reps, library
        self.metrics = require("rliable.metrics", "the results report's statistics")

    def _estimate(self, name, scores, fn):
        seed = zlib.crc32(name.encode())
        # rliable's StratifiedBootstrap draws from numpy's global generator, whatever
        # random_state says: seed both, and give the global one back as it was
        state = np.random.get_state()
        np.random.seed(seed)
        try:
            with warnings.catch_warnings():  # arch: random_state is deprecated (honoured)
                warnings.simplefilter("ignore")
                point, ci = self.library.get_interval_estimates(
                    {name: scores}, _per_distinct_resample(fn), reps=self.reps,
                    random_state=np.random.RandomState(seed))
        finally:
            np.random.set_state(state)
        return float(np.ravel(point[name])[0]), tuple(float(c) for c in np.ravel(ci[name]))

    def iqm(self, name: str, values) -> tuple[float, tuple[float, float] | None]:
        x = np.asarray(values, dtype=float)[:, None]
        if len(x) < 2:
            return float(x.mean()), None
        return self._estimate(name, x, lambda s: np.array([self.metrics.aggregate_iqm(s)]))

    def improvement(self, name: str, xs, ys) -> tuple[float, tuple[float, float]] | None:
        """P(X > Y) over pairs of runs, with its interval; None below :data:`MIN_RUNS` each.

        With two runs a side the interval says nothing: all four pairs fall one way by
        chance once in six (under exchangeable runs), and every resample then gives the same
        P, an interval of one point. With three a side, 8 of 9 pairs one way is what takes the
        interval off 0.5."""
        if len(xs) < MIN_RUNS or len(ys) < MIN_RUNS:
            return None
        x, y = (np.asarray(v, dtype=float)[:, None] for v in (xs, ys))
        return self._estimate(name, (x, y), self.metrics.probability_of_improvement)


def verdict(p) -> str:
    if p is None:
        return "-"
    lo, hi = p[1]
    return "ahead" if lo > 0.5 else "behind" if hi < 0.5 else "not separated"

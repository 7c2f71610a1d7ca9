"""Single-observation inference latency of one defender's actor: what an onboard loop pays.

One observation ``(1, obs_dim)`` in, one action out, one thread, for the same network run as:
torch eager (the exported plain ``nn.Sequential`` of one defender), TorchScript (the exported
``.pt``, loaded back), ONNX Runtime (the exported ``.onnx``, one intra-op thread), and, for
scale, the whole training-time TensorDictModule actor (every defender at once). Median and
p99 in microseconds over ``--calls`` calls after a warm-up; the backends are interleaved in
rounds so that load coming and going on a shared machine hits them alike. The network is the
recipe's actor (``--recipe``, default emfac_5v5: 128 x 128 ReLU, tanh out) freshly
initialised, or a trained run's (``--run``). At 20 Hz a control step has 50 000 us.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def _actor(recipe: str | None, run: str | None):
    from emfac.envs import env_info, make_env
    from emfac.recipes import compose
    from emfac.registry import ACTORS

    if run:
        from emfac.export import load_run

        cfg, actor, env, _ = load_run(Path(run))
        return cfg, actor, env
    import emfac.modules  # noqa: F401

    cfg = compose(recipe)
    env = make_env(cfg, 1, seed=0)
    return cfg, ACTORS.get_or_raise(cfg.algo.actor)(env_info(env), cfg).eval(), env


def _percentiles(samples_ns: list[int]) -> tuple[float, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def run(recipe: str = "emfac_5v5", run_dir: str | None = None, calls: int = 3000,
        rounds: int = 10) -> list[dict]:
    import onnxruntime as ort
    from tensordict import TensorDict

    from emfac.export import _save, defender_actors

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg, actor, env = _actor(recipe, run_dir)
        n, obs_dim = env.n_defenders, env.obs_dim
        plain = defender_actors(actor)[0]
        tmp = Path(tempfile.mkdtemp(prefix="emfac-bench-"))
        _save(plain, obs_dim, tmp / "d0.onnx", "onnx", {})
        _save(plain, obs_dim, tmp / "d0.pt", "torchscript", {})
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scripted = torch.jit.load(str(tmp / "d0.pt")).eval()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        sess = ort.InferenceSession(str(tmp / "d0.onnx"), opts,
                                    providers=["CPUExecutionProvider"])
        obs = env.reset()[("defenders", "observation")][0]  # (n, obs_dim), a real one
        x_t = obs[:1].clone()
        x_np = x_t.numpy().copy()
        td_all = TensorDict({"defenders": TensorDict({"observation": obs[None]},
                                                     batch_size=(1, n))}, batch_size=(1,))

        def eager():
            with torch.inference_mode():
                plain(x_t)

        def script():
            with torch.inference_mode():
                scripted(x_t)

        def onnx():
            sess.run(None, {"observation": x_np})

        def whole():
            with torch.inference_mode():
                actor(td_all)

        backends = {"torch eager (one defender)": eager, "TorchScript (one defender)": script,
                    "ONNX Runtime (one defender)": onnx,
                    f"torch eager, whole TensorDictModule actor ({n} defenders)": whole}
        samples = {k: [] for k in backends}
        for f in backends.values():
            for _ in range(200):
                f()
        per_round = max(1, calls // rounds)
        for _ in range(rounds):
            for name, f in backends.items():
                s = samples[name]
                for _ in range(per_round):
                    t0 = time.perf_counter_ns()
                    f()
                    s.append(time.perf_counter_ns() - t0)
        rows = []
        for name, s in samples.items():
            med, p99 = _percentiles(s)
            rows.append({"backend": name, "median_us": med, "p99_us": p99, "calls": len(s)})
    finally:
        torch.set_num_threads(threads)
    print(f"\nsingle-observation inference, {cfg.recipe} actor "
          f"({'trained: ' + run_dir if run_dir else 'fresh weights'}), obs_dim {obs_dim}, "
          f"hidden {list(cfg.algo.hidden)}, 1 thread (onnxruntime {ort.__version__}, "
          f"torch {torch.__version__})")
    print(f"{'backend':58s} {'median us':>10s} {'p99 us':>10s}")
    for r in rows:
        print(f"{r['backend']:58s} {r['median_us']:10.1f} {r['p99_us']:10.1f}")
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="emfac_5v5")
    p.add_argument("--run", default=None, help="a trained run dir instead of fresh weights")
    p.add_argument("--calls", type=int, default=3000)
    args = p.parse_args(argv)
    run(args.recipe, args.run, args.calls)


if __name__ == "__main__":
    main()

"""A trained actor out of PyTorch: one ONNX or TorchScript file per defender, and ``policy.json``.

    emfac export <run-dir> [--format onnx|torchscript] [--out DIR] [--check N]

Each file is a deterministic actor ``observation (batch, obs_dim) -> action (batch, 2)`` in
[-1, 1] for one defender: slice ``k`` of the per-agent weight stacks of
:class:`emfac.modules.mlp.PerAgentMLP` as plain ``torch.nn`` layers (Linear, LayerNorm,
activations), so the graph holds nothing but matrix products and element-wise maps. An actor
with shared parameters (``algo.share_params=true``) is the same network for every defender and
exports as one file; the dynamics type it needs is in the observation (``self`` feature 8,
``type / 15``). ``policy.json`` beside the files describes the observation layout, the meaning
of the actions per dynamics type, the recipe, the scale and the checkpoint's frames, and the
parity measured at export: the exported files against the torch actor over ``--check``
observations of real rollouts (the export fails above ``1e-5``). docs/deployment.md.
"""
from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from emfac.extras import require
from emfac.recipes import RecipeError

FORMATS = {"onnx": ".onnx", "torchscript": ".pt"}
PARITY_TOL = 1e-5
INPUT_NAME, OUTPUT_NAME = "observation", "action"


# -- loading a run --------------------------------------------------------------------------
def load_run(run_dir: Path, overrides=()):
    """``(cfg, actor, env, checkpoint)`` of a run dir: its config and last checkpoint's actor
    (in eval mode), and a one-game environment built from the run's ``env`` section."""
    import emfac.modules  # noqa: F401  (registers the actors)
    from emfac.envs import env_info, make_env
    from emfac.recipes import load_run_config
    from emfac.registry import ACTORS

    run_dir = Path(run_dir)
    # the exported policy and its checks run on the CPU, wherever the run trained
    cfg = load_run_config(run_dir, [*overrides, "trainer.device=cpu"])
    if cfg.env.name != "perimeter_defense":
        # the exported policy's spec, its fault checks and the replay are the game's
        raise RecipeError(f"{run_dir}: export and replay play the perimeter-defense game; "
                          f"this run trained on env.name={cfg.env.name!r}")
    ckpt = run_dir / "checkpoints" / "last.pt"
    if not ckpt.exists():
        raise RecipeError(f"{run_dir}: no checkpoints/last.pt")
    env = make_env(cfg, 1, seed=int(cfg.eval.seed))
    actor = ACTORS.get_or_raise(cfg.algo.actor)(env_info(env), cfg)
    sd = torch.load(ckpt, weights_only=True, map_location="cpu")
    try:
        actor.load_state_dict(sd["actor"])
    except RuntimeError as e:
        raise RecipeError(
            f"{ckpt} does not fit the actor of {cfg.recipe!r}: {str(e).splitlines()[0]}"
        ) from None
    actor.eval()
    return cfg, actor, env, {"path": str(ckpt), "frames": int(sd.get("frames", 0)),
                             "updates": int(sd.get("updates", 0))}


# -- one plain network per defender ---------------------------------------------------------
class DefenderActor(nn.Module):
    """One defender's actor as plain layers: ``front`` (input features, e.g. the type's
    one-hot), an optional constant agent one-hot, then ``net``."""

    def __init__(self, front: nn.Module, net: nn.Sequential, agent_onehot: torch.Tensor | None):
        super().__init__()
        self.front = front
        self.net = net
        if agent_onehot is None:
            self.agent_onehot = None
        else:
            self.register_buffer("agent_onehot", agent_onehot)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        x = self.front(observation)
        if self.agent_onehot is not None:
            x = torch.cat([x, self.agent_onehot.expand(x.shape[0], -1)], -1)
        return self.net(x)


def _plain_layer(layer: nn.Module, s: int) -> nn.Module:
    """Stack ``s`` of a per-agent layer as a plain ``torch.nn`` layer (a copy)."""
    from emfac.modules import mlp

    with torch.no_grad():
        if isinstance(layer, mlp.PerAgentLinear):
            lin = nn.Linear(layer.in_features, layer.out_features)
            lin.weight.copy_(layer.weight[s].T)
            lin.bias.copy_(layer.bias[s, 0])
            return lin
        if type(layer).__name__ == "PerAgentLayerNorm":
            norm = nn.LayerNorm(layer.features)
            norm.weight.copy_(layer.weight[s, 0])
            norm.bias.copy_(layer.bias[s, 0])
            return norm
    if isinstance(layer, nn.ReLU):
        return nn.ReLU()
    if isinstance(layer, (nn.Tanh, nn.ELU, nn.LeakyReLU, nn.Identity)):
        return type(layer)(**({"negative_slope": layer.negative_slope}
                              if isinstance(layer, nn.LeakyReLU) else {}))
    raise RecipeError(f"export: no plain equivalent of the actor's layer {layer!r}")


def defender_actors(actor) -> list[nn.Module]:
    """The actor's networks as plain modules: one per defender, or one for a shared actor."""
    import copy

    from emfac.modules.mlp import PerAgentMLP

    net = getattr(actor, "module", actor)
    if not isinstance(net, PerAgentMLP):
        if not any(True for _ in actor.parameters()):
            raise RecipeError("export: this recipe's policy is scripted; there is no network "
                              "to export")
        raise RecipeError(f"export: only the per-agent MLP actor (algo.mlp=per_agent) can be "
                          f"exported, this actor is {type(net).__name__}")
    n = net.n_agents
    shared = bool(getattr(net, "share_params", False))
    agent_id = bool(getattr(net, "agent_id", False))
    front = copy.deepcopy(getattr(net, "front", nn.Identity()))
    if shared and not agent_id:
        return [DefenderActor(front, nn.Sequential(*[_plain_layer(m, 0) for m in net.net]), None)
                .eval()]
    out = []
    for k in range(n):
        onehot = torch.eye(n)[k : k + 1] if agent_id else None
        s = 0 if shared else k
        seq = nn.Sequential(*[_plain_layer(m, s) for m in net.net])
        out.append(DefenderActor(copy.deepcopy(front), seq, onehot).eval())
    return out


# -- writing --------------------------------------------------------------------------------
def _save(module: nn.Module, obs_dim: int, path: Path, fmt: str, meta: dict) -> None:
    example = torch.zeros(1, obs_dim)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit's and the legacy exporter's deprecations
        if fmt == "onnx":
            require("onnx", "emfac export --format onnx")
            torch.onnx.export(
                module, (example,), str(path), input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                opset_version=17, dynamo=False,
            )
            onnx = require("onnx", "emfac export --format onnx")
            model = onnx.load(str(path))
            for k, v in meta.items():
                model.metadata_props.add(key=k, value=str(v))
            onnx.save(model, str(path))
        else:
            traced = torch.jit.trace(module, example)
            torch.jit.save(traced, str(path), _extra_files={"meta.json": json.dumps(meta)})


class ExportedPolicy:
    """Exported files run through ONNX Runtime (one session per file, one thread each) or
    TorchScript: ``act(k, obs (batch, obs_dim)) -> (batch, 2)`` for defender ``k``."""

    def __init__(self, directory: Path, fmt: str | None = None, threads: int = 1):
        directory = Path(directory)
        self.spec = json.loads((directory / "policy.json").read_text())
        self.format = fmt or self.spec["format"]
        files = [directory / f["file"] for f in self.spec["files"]]
        if self.format == "onnx":
            ort = require("onnxruntime", "running an exported ONNX policy")

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            opts.log_severity_level = 3
            self.sessions = [ort.InferenceSession(str(f), opts, providers=["CPUExecutionProvider"])
                             for f in files]
            self._run = lambda s, x: s.run(None, {INPUT_NAME: x})[0]
        else:
            self.sessions = [torch.jit.load(str(f)).eval() for f in files]

            def run(s, x):
                with torch.no_grad():
                    return s(torch.from_numpy(x)).numpy()

            self._run = run
        self.one_file = self.spec["one_file"]

    def act(self, k: int, obs: np.ndarray) -> np.ndarray:
        s = self.sessions[0 if self.one_file else k]
        return self._run(s, np.ascontiguousarray(obs, dtype=np.float32))


def rollout_observations(cfg, actor, count: int, seed: int = 0, num_envs: int = 64,
                         noise: float = 0.3) -> torch.Tensor:
    """``count`` observations per defender, ``(count, n, obs_dim)``, from rollouts of the actor
    with Gaussian action noise ``noise`` (wider coverage than the deterministic policy) on a
    batched environment of the run's game, episodes following each other."""
    from emfac.envs import make_env

    env = make_env(cfg, num_envs, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    key = ("defenders", "observation")
    out, have = [], 0
    td = env.reset()
    with torch.no_grad():
        while have < count:
            out.append(td.get(key).clone())
            have += num_envs
            td = actor(td)
            a = td.get(("defenders", "action"))
            a = (a + noise * torch.randn(a.shape, generator=gen)).clamp(-1, 1)
            td.set(("defenders", "action"), a)
            _, td = env.step_and_maybe_reset(td)
    obs = torch.cat(out)[:count]
    return obs


def max_abs_diff(actor, policy: ExportedPolicy, obs: torch.Tensor) -> float:
    """Largest |exported - torch actor| over ``obs`` (count, n, obs_dim), every defender."""
    from tensordict import TensorDict

    with torch.no_grad():
        td = TensorDict({"defenders": TensorDict({"observation": obs}, batch_size=obs.shape[:2])},
                        batch_size=obs.shape[:1])
        ref = actor(td).get(("defenders", "action")).numpy()
    x = obs.numpy()
    worst = 0.0
    for k in range(obs.shape[1]):
        got = policy.act(k, x[:, k])
        worst = max(worst, float(np.abs(got - ref[:, k]).max()))
    return worst


def _describe_observation(layout: dict, n: int) -> dict:
    names = ["x", "y", "z", "yaw", "pitch", "vx", "vy", "vz", "type_over_15"]
    for k in range(n - 1):
        names += [f"other{k}_distance", f"other{k}_pitch", f"other{k}_yaw"]
    names += ["target_distance", "target_pitch", "target_yaw"]
    if "extra" in layout:
        names += ["breach_dx", "breach_dy", "breach_dz", "attacker_vx", "attacker_vy",
                  "attacker_vz"]
    if "turn_rate" in layout:  # a gyro's reading, over the type's omega_max
        names += ["yaw_rate_over_omega_max", "pitch_rate_over_omega_max"]
    return {
        "layout": {k: [s.start, s.stop] for k, s in layout.items()},
        "names": names,
        "units": "lengths in perimeter radii R, angles in radians, speeds in R/s",
        "others_order": "defender i's k-th other block is defender k if k < i, else k + 1",
        "gone_defender_block": "a defender that is done shows as (obs_far_distance, 0, 0)",
        "relative_angles": "bearing of the other body minus the own heading; yaw in [-pi, pi)",
    }


def _describe_actions() -> dict:
    from perimeter_defense.dynamics import PARADIGM_NAMES, VELOCITY, dynamics_table

    meaning = {
        "missile": "yaw and pitch rates: rate = a * omega_max (rad/s)",
        "acceleration": "yaw and pitch rate increments: rate += a * alpha_max * dt, clipped "
                        "to omega_max",
        "velocity": "heading relative to the line of sight to the assigned attacker: "
                    "yaw = yaw_LOS + a[0] * pi, pitch = pitch_LOS + a[1] * pi / 2",
    }
    types = []
    for t in dynamics_table():
        p = PARADIGM_NAMES[t.paradigm]
        types.append({"type": t.index, "control": t.name, "paradigm": p, "speed": t.speed,
                      "wind_gain": t.wind_gain, "tau": t.tau,
                      "omega_max": None if t.paradigm == VELOCITY else t.omega_max,
                      "alpha_max": t.alpha_max if p == "acceleration" else None})
    return {"shape": [2], "range": [-1.0, 1.0], "components": ["yaw", "pitch"],
            "per_paradigm": meaning, "types": types,
            "type_in_observation": "self feature 8 holds type / 15; the type is drawn per "
                                   "episode, so every file serves every type"}


def export_run(run_dir: Path, fmt: str = "onnx", out: Path | None = None,
               check: int = 10_000, seed: int = 0) -> dict:
    """Write the files and ``policy.json`` into ``out`` (default ``<run-dir>/export/<fmt>``),
    check their parity over ``check`` rollout observations, return the policy description."""
    from omegaconf import OmegaConf

    if fmt not in FORMATS:
        raise RecipeError(f"export: --format must be one of {sorted(FORMATS)}, got {fmt!r}")
    run_dir = Path(run_dir)
    cfg, actor, env, ckpt = load_run(run_dir)
    modules = defender_actors(actor)
    out = Path(out) if out is not None else run_dir / "export" / fmt
    out.mkdir(parents=True, exist_ok=True)
    n, obs_dim = env.n_defenders, env.obs_dim
    net = actor.module
    shared = bool(getattr(net, "share_params", False)) and not getattr(net, "agent_id", False)
    files = []
    for k, module in enumerate(modules):
        name = ("defenders" if shared else f"defender_{k}") + FORMATS[fmt]
        meta = {"recipe": cfg.recipe, "defender": "all" if shared else k,
                "frames": ckpt["frames"], "input": INPUT_NAME, "output": OUTPUT_NAME}
        _save(module, obs_dim, out / name, fmt, meta)
        files.append({"defender": "all" if shared else k, "file": name,
                      "sha256": hashlib.sha256((out / name).read_bytes()).hexdigest()})
    env_kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    spec = {
        "format": fmt,
        "recipe": str(cfg.recipe),
        "algo": str(cfg.algo.name),
        "scale": f"{n}v{env.n_attackers}",
        "n_defenders": n,
        "n_attackers": env.n_attackers,
        "seed": int(cfg.seed),
        "frames": ckpt["frames"],
        "updates": ckpt["updates"],
        "checkpoint": ckpt["path"],
        "shared_params": bool(getattr(net, "share_params", False)),
        "one_file": shared,
        "files": files,
        "input": {"name": INPUT_NAME, "shape": ["batch", obs_dim], "dtype": "float32"},
        "output": {"name": OUTPUT_NAME, "shape": ["batch", 2], "dtype": "float32"},
        "observation": {"dim": obs_dim, **_describe_observation(env.obs_layout, n)},
        "normalisation": (
            "none required: the file takes the raw observation of the environment; "
            + ("a LayerNorm on the input is baked in; " if _has(actor, "PerAgentLayerNorm")
               else "")
            + ("the type's one-hot is computed inside from feature 8; "
               if _has(actor, "TypeOneHot") else "")
            + "the output is tanh-bounded to [-1, 1]"),
        "action": _describe_actions(),
        "env_config": env_kwargs,
        "dt": float(env.cfg.dt),
        "torch": torch.__version__,
    }
    (out / "policy.json").write_text(json.dumps(spec, indent=2) + "\n")
    if check:
        obs = rollout_observations(cfg, actor, int(check), seed=seed)
        diff = max_abs_diff(actor, ExportedPolicy(out, fmt), obs)
        spec["parity"] = {"observations_per_defender": int(obs.shape[0]),
                          "max_abs_diff": diff, "tolerance": PARITY_TOL}
        (out / "policy.json").write_text(json.dumps(spec, indent=2) + "\n")
        if not diff <= PARITY_TOL:
            raise RuntimeError(f"export: the {fmt} files differ from the torch actor by {diff:.3g}"
                               f" (> {PARITY_TOL}) over {obs.shape[0]} observations")
    return spec


def _has(actor, cls_name: str) -> bool:
    return any(type(m).__name__ == cls_name for m in actor.modules())


__all__ = ["ExportedPolicy", "defender_actors", "export_run", "load_run", "max_abs_diff",
           "rollout_observations"]

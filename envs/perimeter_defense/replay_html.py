"""One episode as a self-contained, interactive 3D HTML page (Plotly, its JavaScript inlined).

The page shows the hemisphere (translucent) and the ground, every defender's trajectory
coloured by its control type, the attackers' trajectories, each attacker's breach point B*,
the captures and breaches where and when they happened, a time slider with play and pause
moving every body along its path, a legend, and equal axes. It opens offline: nothing is
fetched. ``python -m perimeter_defense.render --html FILE`` writes one for the scripted
defender, ``emfac replay <run-dir>`` for a trained policy.
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np
import torch

from .dynamics import dynamics_table
from .env import PerimeterDefenseEnv

# one colour per control variant (the table's four): the paradigm matters most to the path
CONTROL_COLOURS = {
    "missile (agile)": "#1f77b4",
    "missile (sluggish)": "#17becf",
    "acceleration": "#2ca02c",
    "velocity": "#9467bd",
}
ATTACKER_COLOUR = "#d62728"
MAX_FRAMES = 150


@torch.no_grad()
def record_episode(env: PerimeterDefenseEnv, policy, max_steps: int | None = None,
                   skip_episodes: int = 0) -> dict:
    """Every step of one episode of a single game (``batch_size=()``): positions, flags, B*,
    and the captures and breaches with their step. ``skip_episodes`` episodes are played
    first (``emfac replay --episode K``)."""
    if tuple(env.batch_size) != ():
        raise ValueError("record_episode needs an environment with batch_size=()")
    for _ in range(skip_episodes):
        td = env.reset()
        for _t in range(max_steps or env.cfg.max_steps):
            td = env.step(policy(td))["next"]
            if td["done"].all():
                break
    td = env.reset()
    frames = [env.positions()]
    for _ in range(max_steps or env.cfg.max_steps):
        td = env.step(policy(td))["next"]
        frames.append(env.positions())
        if td["done"].all():
            break

    def stack(key):
        return torch.stack([f[key] for f in frames]).cpu().numpy()

    d, a = stack("defenders"), stack("attackers")
    alive, spent = stack("attackers_alive"), stack("defenders_spent")
    lost = stack("defenders_lost")
    cfg = env.cfg
    events = []
    for t in range(1, len(frames)):
        gone = np.flatnonzero(alive[t - 1] & ~alive[t])
        captors = list(np.flatnonzero(spent[t] & ~spent[t - 1]))
        for j in gone:
            # the capture is by a defender spent in this step within the capture radius
            dist = [np.linalg.norm(d[t, i] - a[t, j]) for i in captors]
            if captors and min(dist) < cfg.capture_radius + 1e-6:
                i = captors.pop(int(np.argmin(dist)))
                events.append({"kind": "capture", "step": t, "attacker": int(j),
                               "defender": int(i), "where": a[t, j].tolist()})
            else:
                events.append({"kind": "breach", "step": t, "attacker": int(j),
                               "defender": None, "where": a[t, j].tolist()})
        for i in np.flatnonzero(lost[t] & ~lost[t - 1]):
            events.append({"kind": "loss", "step": t, "attacker": None, "defender": int(i),
                           "where": d[t, i].tolist()})
    return {
        "defenders": d, "attackers": a, "attackers_alive": alive,
        "breach_points": stack("breach_points")[0],
        "dynamics_types": stack("dynamics_types")[0],
        "events": events, "dt": float(cfg.dt), "radius": float(cfg.radius),
        "success_rate": float(td["success_rate"]), "collision_rate": float(td["collision_rate"]),
        "breaches": float(td["breaches"]),
    }


def _r(x) -> list:
    """Coordinates rounded to a millimetre of a 1 m perimeter: a small file."""
    return np.round(np.asarray(x, dtype=float), 3).tolist()


def build_figure(ep: dict, title: str | None = None):
    """The Plotly figure of a recorded episode (see the module docstring)."""
    import plotly.graph_objects as go

    R = ep["radius"]
    d, a, alive = ep["defenders"], ep["attackers"], ep["attackers_alive"]
    T, n, m = d.shape[0], d.shape[1], a.shape[1]
    table = dynamics_table()
    ends = [int(np.argmin(alive[:, j])) if not alive[-1, j] else T - 1 for j in range(m)]
    extent = max(float(np.abs(np.concatenate([d, a], 1)[..., :2]).max()), R) * 1.05
    ztop = max(float(np.concatenate([d, a], 1)[..., 2].max()), R) * 1.05
    data = []
    # the perimeter and the ground
    u, v = np.meshgrid(np.linspace(0, 2 * math.pi, 49), np.linspace(0, math.pi / 2, 13))
    data.append(go.Surface(
        x=_r(R * np.cos(u) * np.cos(v)), y=_r(R * np.sin(u) * np.cos(v)), z=_r(R * np.sin(v)),
        opacity=0.25, showscale=False, colorscale=[[0, "#8da0cb"], [1, "#8da0cb"]],
        name="perimeter (hemisphere)", showlegend=True, hoverinfo="skip"))
    g = np.linspace(-extent, extent, 2)
    data.append(go.Surface(
        x=_r(np.tile(g, (2, 1))), y=_r(np.tile(g, (2, 1)).T), z=[[0, 0], [0, 0]],
        opacity=0.35, showscale=False, colorscale=[[0, "#c8b88a"], [1, "#c8b88a"]],
        name="ground", showlegend=True, hoverinfo="skip"))
    # trajectories
    seen = set()
    colours = []
    for i in range(n):
        ty = table[int(ep["dynamics_types"][i])]
        colour = CONTROL_COLOURS[ty.name]
        colours.append(colour)
        data.append(go.Scatter3d(
            x=_r(d[:, i, 0]), y=_r(d[:, i, 1]), z=_r(d[:, i, 2]), mode="lines",
            line={"color": colour, "width": 5}, name=f"defenders: {ty.name}",
            legendgroup=ty.name, showlegend=ty.name not in seen,
            hovertext=f"defender {i}, type {ty.index} ({ty.name}, {ty.speed:g} R/s)",
            hoverinfo="text"))
        seen.add(ty.name)
    for j in range(m):
        e = ends[j] + 1
        data.append(go.Scatter3d(
            x=_r(a[:e, j, 0]), y=_r(a[:e, j, 1]), z=_r(a[:e, j, 2]), mode="lines",
            line={"color": ATTACKER_COLOUR, "width": 4, "dash": "dash"}, name="attackers",
            legendgroup="attackers", showlegend=j == 0, hovertext=f"attacker {j}",
            hoverinfo="text"))
    bp = ep["breach_points"]
    data.append(go.Scatter3d(
        x=_r(bp[:, 0]), y=_r(bp[:, 1]), z=_r(bp[:, 2]), mode="markers",
        marker={"symbol": "diamond", "size": 5, "color": "#7f0000"},
        name="breach point B*", hovertext=[f"B* of attacker {j}" for j in range(m)],
        hoverinfo="text"))
    dt = ep["dt"]
    styles = {"capture": ("cross", "black", "capture"), "breach": ("circle-open", ATTACKER_COLOUR,
                                                               "breach"),
              "loss": ("square-open", "#555555", "defender lost")}
    for kind, (symbol, colour, label) in styles.items():
        ev = [e for e in ep["events"] if e["kind"] == kind]
        if not ev and kind == "loss":
            continue
        w = np.array([e["where"] for e in ev]).reshape(-1, 3)
        text = [(f"attacker {e['attacker']} intercepted by defender {e['defender']}"
                 if kind == "capture" else f"attacker {e['attacker']} breached"
                 if kind == "breach" else f"defender {e['defender']} lost")
                + f" at t = {e['step'] * dt:.2f} s" for e in ev]
        data.append(go.Scatter3d(
            x=_r(w[:, 0]), y=_r(w[:, 1]), z=_r(w[:, 2]), mode="markers",
            marker={"symbol": symbol, "size": 7, "color": colour},
            name=f"{label} (where, when)", hovertext=text, hoverinfo="text"))
    # the animated bodies: their current positions, and the events so far
    stride = max(1, math.ceil(T / MAX_FRAMES))
    steps = list(range(0, T, stride))
    if steps[-1] != T - 1:
        steps.append(T - 1)
    first = len(data)

    def bodies(t, style=False):
        at = np.minimum(t, ends)
        att = a[at, np.arange(m)]
        grey = [ATTACKER_COLOUR if alive[t, j] else "#999999" for j in range(m)]
        if not style:  # a frame carries only what changes
            return [go.Scatter3d(x=_r(d[t, :, 0]), y=_r(d[t, :, 1]), z=_r(d[t, :, 2])),
                    go.Scatter3d(x=_r(att[:, 0]), y=_r(att[:, 1]), z=_r(att[:, 2]),
                                 marker={"color": grey})]
        return [
            go.Scatter3d(x=_r(d[t, :, 0]), y=_r(d[t, :, 1]), z=_r(d[t, :, 2]), mode="markers",
                         marker={"size": 6, "color": colours,
                                 "line": {"width": 1, "color": "black"}},
                         name="defenders now", hoverinfo="skip"),
            go.Scatter3d(x=_r(att[:, 0]), y=_r(att[:, 1]), z=_r(att[:, 2]), mode="markers",
                         marker={"size": 5, "color": grey, "symbol": "circle"},
                         name="attackers now", hoverinfo="skip"),
        ]

    data += bodies(0, style=True)
    frames = [go.Frame(data=bodies(t), traces=[first, first + 1], name=f"{t}") for t in steps]
    slider = {
        "active": 0, "x": 0.05, "len": 0.9, "y": 0, "currentvalue": {"prefix": "t = "},
        "steps": [{"label": f"{t * dt:.2f} s", "method": "animate",
                   "args": [[f"{t}"], {"mode": "immediate", "frame": {"duration": 0,
                                                                     "redraw": True},
                                       "transition": {"duration": 0}}]} for t in steps],
    }
    play = {"type": "buttons", "direction": "left", "x": 0.05, "y": 0.08, "xanchor": "left",
            "showactive": False, "buttons": [
                {"label": "play", "method": "animate",
                 "args": [None, {"frame": {"duration": 50, "redraw": True}, "fromcurrent": True,
                                 "transition": {"duration": 0}}]},
                {"label": "pause", "method": "animate",
                 "args": [[None], {"mode": "immediate", "frame": {"duration": 0,
                                                                  "redraw": False}}]}]}
    axis = {"showbackground": False}
    fig = go.Figure(data=data, frames=frames)
    fig.update_layout(
        title={"text": title or "", "font": {"size": 14}},
        scene={"xaxis": {**axis, "title": "x / R", "range": [-extent, extent]},
               "yaxis": {**axis, "title": "y / R", "range": [-extent, extent]},
               "zaxis": {**axis, "title": "z / R", "range": [0, ztop]},
               # equal axes: one unit is as long on every axis
               "aspectmode": "manual",
               "aspectratio": {"x": 1, "y": 1, "z": ztop / (2 * extent)},
               "camera": {"eye": {"x": 1.1, "y": -1.1, "z": 0.7}}},
        legend={"x": 0.0, "y": 1.0, "bgcolor": "rgba(255,255,255,0.7)"},
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        updatemenus=[play], sliders=[slider],
    )
    return fig


def write_html(ep: dict, path: str, title: str | None = None) -> str:
    """The page for a recorded episode, written atomically; returns ``path``."""
    fig = build_figure(ep, title)
    html = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False,
                       config={"displaylogo": False, "responsive": True})
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".html", dir=folder)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(html)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
    return path


def episode_title(ep: dict, who: str) -> str:
    n, m = ep["defenders"].shape[1], ep["attackers"].shape[1]
    return (f"{who}, {n}v{m}: success {ep['success_rate']:.0%}, breaches "
            f"{ep['breaches']:.0f}, collisions {ep['collision_rate']:.1%}")


__all__ = ["build_figure", "episode_title", "record_episode", "write_html"]

"""Section V-A: the Nash strategies checked in simulation, and the winning regions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from .registry import experiment
from .report import markdown_table, pyplot, save_png, write_csv, write_markdown

SAMPLES = {"smoke": 32, "local": 1000, "paper": 5000}


def _random_defenders(n, gen, lo=0.1, hi=0.8):
    u = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    u[:, 2] = u[:, 2].abs()
    u = u / u.norm(dim=-1, keepdim=True)
    return u * (lo + (hi - lo) * torch.rand(n, 1, generator=gen, dtype=torch.float64))


def _upper_directions(n, gen):
    u = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    u[:, 2] = u[:, 2].abs()
    return u / u.norm(dim=-1, keepdim=True)


@experiment("nash_verification", {"attacker_speed": 1.0, "defender_speed": 0.8,
                                  "attacker_offset": 0.1, "samples": None})
def nash_verification(cfg, out: Path) -> None:
    """Times to the breach point and payoff in the paper's three strategy settings."""
    from perimeter_defense.nash import simulate_duel, zero_payoff_surface

    n = int(cfg.samples or SAMPLES[cfg.budget])
    gen = torch.Generator().manual_seed(int(cfg.seed))
    va, vd = float(cfg.attacker_speed), float(cfg.defender_speed)
    # the paper starts every duel on the zero-payoff surface: both Nash -> they tie at B*
    D = _random_defenders(n, gen)
    A, ok = zero_payoff_surface(D, 1.0, va, vd, directions=_upper_directions(n, gen))
    D, A = D[ok], A[ok]
    kw = {"radius": 1.0, "attacker_speed": va, "defender_speed": vd, "dt": 0.01, "capture_radius": 0.02}
    both = simulate_duel(D, A, **kw)
    line = simulate_duel(D, A, defender_policy="line", **kw)
    off = simulate_duel(D, A, attacker_policy="offset", attacker_offset=float(cfg.attacker_offset),
                        generator=torch.Generator().manual_seed(int(cfg.seed) + 1), **kw)
    settings = {
        # (1) both fly straight to B*
        "both Nash": (both.defender_time, both.attacker_time),
        # (2) the defender flies to where the A-D line enters the dome, and only then to B*
        "only attacker Nash": (
            line.defender_time + (line.breach_point - line.defender_aim).norm(dim=-1) / vd,
            line.attacker_time),
        # (3) the attacker aims off B*; the defender sees its breach point and flies straight there
        "only defender Nash": ((D - off.attacker_aim).norm(dim=-1) / vd, off.attacker_time),
    }
    rows, table = [], []
    for name, (t_d, t_a) in settings.items():
        p = (t_d - t_a).numpy()
        for i in range(len(p)):
            rows.append({"setting": name, "sample": i, "defender_time": float(t_d[i]),
                         "attacker_time": float(t_a[i]), "payoff": float(p[i])})
        table.append({"setting": name, "samples": len(p), "defender_time": float(t_d.mean()),
                      "attacker_time": float(t_a.mean()), "payoff_mean": float(p.mean()),
                      "payoff_min": float(p.min()), "payoff_max": float(p.max())})
    intercept_at_b = (both.intercept_time - both.attacker_time).abs()
    p2 = settings["only attacker Nash"][0] - settings["only attacker Nash"][1]
    p3 = settings["only defender Nash"][0] - settings["only defender Nash"][1]
    share2, share3 = float((p2 > 0).double().mean()), float((p3 < 0).double().mean())
    write_csv(out / "nash_verification.csv", rows)
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), sharey=False)
    for ax, (name, (t_d, t_a)) in zip(axes, settings.items()):
        ax.boxplot([t_d.numpy(), t_a.numpy(), (t_d - t_a).numpy()], showfliers=False)
        ax.set_xticks([1, 2, 3], ["defender\ntime", "attacker\ntime", "payoff\nP = tD - tA"])
        ax.axhline(0, color="0.6", linewidth=0.8)
        ax.set_title(name, fontsize=10)
    axes[0].set_ylabel("seconds")
    save_png(fig, out / "nash_verification.png")
    write_markdown(out / "summary.md", f"""# Nash verification (Section V-A)

`emfac experiment nash_verification budget={cfg.budget}`: {len(D)} duels, attacker speed {va},
defender speed {vd}, both started on the zero-payoff surface of their defender (so that under
equilibrium they reach B* together, as in the paper). P = defender time - attacker time to the
attacker's actual breach point (P > 0: the attacker wins).

{markdown_table(table)}
Both Nash: the simulated capture happens when the attacker reaches B* (mean |t_capture - t_A|
= {float(intercept_at_b[torch.isfinite(intercept_at_b)].mean()):.2e} s over the captured duels).
The deviating defender (2) gives the attacker a positive margin (P > 0) in {share2:.1%} of the
duels; the deviating attacker (3) hands the defender a negative one (P < 0) in {share3:.1%}: a
unilateral deviation costs the deviator wherever these shares are 100 %, as Theorem 1 says.

![nash](nash_verification.png)
""")


@experiment("winning_region", {"defender": [0.2, 0.2, 0.0], "attacker_speed": 1.0,
                               "defender_speed": 0.8, "samples": None})
def winning_region(cfg, out: Path) -> None:
    """The zero-payoff surface for a fixed defender, with simulated winners of sampled starts."""
    from perimeter_defense.nash import optimal_breach_point, simulate_duel, zero_payoff_surface

    va, vd = float(cfg.attacker_speed), float(cfg.defender_speed)
    D = torch.tensor(list(cfg.defender), dtype=torch.float64)
    res = {"smoke": 16, "local": 48, "paper": 96}[cfg.budget]
    az = torch.linspace(-math.pi, math.pi, 2 * res, dtype=torch.float64)
    el = torch.linspace(0, math.pi / 2, res // 2, dtype=torch.float64)
    AZ, EL = torch.meshgrid(az, el, indexing="ij")
    dirs = torch.stack((EL.cos() * AZ.cos(), EL.cos() * AZ.sin(), EL.sin()), -1)
    surface, ok = zero_payoff_surface(D, 1.0, va, vd, directions=dirs)
    n = int(cfg.samples or {"smoke": 64, "local": 600, "paper": 3000}[cfg.budget])
    gen = torch.Generator().manual_seed(int(cfg.seed))
    r_out = float(surface[ok].norm(dim=-1).max()) * 1.3
    r = 1.02 + (r_out - 1.02) * torch.rand(n, generator=gen, dtype=torch.float64)
    starts = r.unsqueeze(-1) * _upper_directions(n, gen)
    _, payoff = optimal_breach_point(D, starts, 1.0, va, vd)
    duel = simulate_duel(D.expand_as(starts), starts, radius=1.0, attacker_speed=va,
                         defender_speed=vd, dt=0.01, capture_radius=0.02)
    sim_attacker = duel.attacker_wins
    predicted = payoff > 0
    margin = payoff.abs() > 0.05  # ties within a capture radius's time are decided by epsilon
    agree = float((sim_attacker == predicted)[margin].float().mean())
    rows = [{"x": float(a[0]), "y": float(a[1]), "z": float(a[2]), "payoff": float(p),
             "attacker_wins_simulated": bool(w)} for a, p, w in zip(starts, payoff, sim_attacker)]
    write_csv(out / "winning_region_samples.csv", rows)
    write_csv(out / "zero_payoff_surface.csv", [
        {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])} for p in surface[ok]])
    plt = pyplot()
    fig = plt.figure(figsize=(6.5, 5))
    ax = fig.add_subplot(projection="3d")
    S = surface.numpy()
    ax.plot_surface(S[..., 0], S[..., 1], S[..., 2], alpha=0.25, color="tab:gray", linewidth=0)
    s = starts.numpy()
    w = sim_attacker.numpy()
    ax.scatter(*s[w].T, s=6, color="tab:red", label="attacker wins (simulated)")
    ax.scatter(*s[~w].T, s=6, color="tab:blue", label="defender wins (simulated)")
    ax.scatter(*D.numpy(), s=40, color="black", marker="*", label="defender")
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(0, np.pi / 2, 8))
    ax.plot_wireframe(np.cos(u) * np.cos(v), np.sin(u) * np.cos(v), np.sin(v), color="0.5",
                      linewidth=0.3)
    ax.set_title(f"zero-payoff surface, D = {list(cfg.defender)}, v_A = {va}, v_D = {vd}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    save_png(fig, out / "winning_region.png")
    write_markdown(out / "summary.md", f"""# Winning region (Theorem 4, Section V-A)

`emfac experiment winning_region budget={cfg.budget}`: defender at {list(cfg.defender)},
attacker speed {va}, defender speed {vd}. The zero-payoff surface was found on
{int(ok.sum())} of {ok.numel()} rays (a root on every ray means the attacker-wins region is
bounded by a closed surface around the dome). {n} attacker starts sampled between the dome and
{r_out:.2f} R were simulated with both players on their Nash strategies: the simulated winner
agrees with the sign of P for {agree:.1%} of the starts whose |P| > 0.05 s (closer ties are decided
by the capture radius, which the payoff ignores).

![region](winning_region.png)
""")

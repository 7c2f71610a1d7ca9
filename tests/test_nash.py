"""The Nash solver against an independent brute force, and the paper's claims (Section II).

The brute force maximises P over a dense lattice of the hemisphere plus the ground ring and
refines the best few points with scipy on spherical coordinates (z >= 0 as a bound): it
knows nothing of the solver's great-circle reduction. The theorem tests assert what
docs/nash.md reports, including where a claim does not hold.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from perimeter_defense.nash import (
    attacker_nash_direction,
    defender_nash_direction,
    line_hemisphere_intersection,
    optimal_breach_point,
    simulate_duel,
    winner,
    zero_payoff_surface,
)
from scipy.optimize import minimize

F64 = torch.float64


# ----------------------------------------------------------------------------- brute force


def _hemisphere_lattice(n: int, n_ring: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = i / n  # equal areas on the hemisphere
    phi = i * math.pi * (3 - math.sqrt(5))
    r = np.sqrt(1 - z**2)
    lattice = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    b = np.linspace(0, 2 * math.pi, n_ring, endpoint=False)
    ring = np.stack([np.cos(b), np.sin(b), np.zeros_like(b)], -1)
    return np.concatenate([lattice, ring])


_LATTICE = _hemisphere_lattice(3000, 720)


def brute_force(D, A, R, va, vd, n_starts=3):
    """Best P, its B, and the best value of another local maximum (-inf if none), by lattice
    search plus SLSQP on (polar angle in [0, pi/2], azimuth) from the best distinct points."""
    pts = _LATTICE * R
    out_p = np.empty(len(D))
    out_b = np.empty((len(D), 3))
    second = np.full(len(D), -np.inf)
    for k in range(len(D)):
        d, a = D[k], A[k]
        vals = np.linalg.norm(pts - d, axis=1) / vd[k] - np.linalg.norm(pts - a, axis=1) / va[k]
        starts = []
        for j in np.argsort(-vals)[:400]:
            if all(np.linalg.norm(pts[j] - pts[s]) > 0.3 * R for s in starts):
                starts.append(j)
                if len(starts) == n_starts:
                    break

        def neg_p(x, d=d, a=a, k=k):
            st, ct, sp, cp = np.sin(x[0]), np.cos(x[0]), np.sin(x[1]), np.cos(x[1])
            b = R * np.array([st * cp, st * sp, ct])
            ud, ua = b - d, b - a
            nd, na = max(np.linalg.norm(ud), 1e-300), max(np.linalg.norm(ua), 1e-300)
            grad_b = -(ud / (vd[k] * nd) - ua / (va[k] * na))
            jt = R * np.array([ct * cp, ct * sp, -st])
            jp = R * np.array([-st * sp, st * cp, 0.0])
            return -(nd / vd[k] - na / va[k]), np.array([grad_b @ jt, grad_b @ jp])

        found = []
        for j in starts:
            b = pts[j] / R
            x0 = [min(math.acos(np.clip(b[2], -1, 1)), math.pi / 2), math.atan2(b[1], b[0])]
            res = minimize(neg_p, x0, jac=True, method="SLSQP",
                           bounds=[(0, math.pi / 2), (None, None)], options={"ftol": 1e-15, "maxiter": 500})
            th, ph = res.x
            found.append((-res.fun, R * np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])))
        found.sort(key=lambda f: -f[0])
        out_p[k], out_b[k] = found[0]
        for p, b in found[1:]:
            if np.linalg.norm(b - found[0][1]) > 1e-2 * R:
                second[k] = max(second[k], p)
    return out_p, out_b, second


def _upper_dirs(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def random_configs(seed: int, n: int, R: float = 1.0):
    """Defenders inside, attackers outside, in four families: anywhere; low attackers with
    defenders on the far side (the floor binds); attackers skimming the dome; O, D, A
    (nearly) collinear. Speed ratios v_A / v_D below, at and above 1."""
    rng = np.random.default_rng(seed)
    q = n // 4
    D, A = [], []
    # anywhere
    D.append(_upper_dirs(rng, q) * (rng.uniform(0, 1, q) ** (1 / 3))[:, None] * 0.98)
    A.append(_upper_dirs(rng, q) * (1 + 10 ** rng.uniform(-2, 0.5, q))[:, None])
    # low attackers, defenders opposite and up
    ad = _upper_dirs(rng, q)
    ad[:, 2] = rng.uniform(0, 0.1, q)
    ad /= np.linalg.norm(ad, axis=1, keepdims=True)
    A.append(ad * (1 + 10 ** rng.uniform(-2, 0.7, q))[:, None])
    d = -ad * rng.uniform(0, 0.9, q)[:, None] + rng.normal(scale=0.2, size=(q, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    D.append(d * np.minimum(1, 0.97 / np.linalg.norm(d, axis=1))[:, None])
    # attackers skimming the dome, defenders near below
    ad = _upper_dirs(rng, q)
    A.append(ad * (1 + 10 ** rng.uniform(-3, -1, q))[:, None])
    d = ad * rng.uniform(0.3, 0.98, q)[:, None] + rng.normal(scale=0.05, size=(q, 3))
    d[:, 2] = np.abs(d[:, 2])
    D.append(d * np.minimum(1, 0.98 / np.linalg.norm(d, axis=1))[:, None])
    # (nearly) collinear
    m = n - 3 * q
    ad = _upper_dirs(rng, m)
    A.append(ad * (1 + 10 ** rng.uniform(-2, 0.7, m))[:, None])
    d = ad * rng.uniform(-0.95, 0.95, m)[:, None]
    d += rng.normal(scale=1e-7, size=(m, 3)) * (rng.uniform(size=m) < 0.5)[:, None]
    d[:, 2] = np.abs(d[:, 2])
    D.append(d)
    D, A = np.concatenate(D) * R, np.concatenate(A) * R
    ratio = np.exp(rng.uniform(math.log(0.4), math.log(2.5), n))
    ratio[rng.uniform(size=n) < 0.25] = 1.0
    vd = rng.uniform(0.5, 2.0, n)
    family = np.repeat([0, 1, 2, 3], [q, q, q, m])
    return D, A, ratio * vd, vd, family


@pytest.fixture(scope="module")
def brute_cases():
    R = 1.5
    D, A, va, vd, family = random_configs(0, 1200, R)
    p, b, second = brute_force(D, A, R, va, vd)
    return {"R": R, "D": D, "A": A, "va": va, "vd": vd, "p": p, "b": b, "second": second,
            "family": family}


# ------------------------------------------------------------------- the solver itself


def test_matches_brute_force(brute_cases):
    c = brute_cases
    R = c["R"]
    B, P = optimal_breach_point(torch.tensor(c["D"]), torch.tensor(c["A"]), R,
                                torch.tensor(c["va"]), torch.tensor(c["vd"]))
    B, P = B.numpy(), P.numpy()
    assert B.dtype == np.float64
    # lengths: P times the defender's speed is a distance
    dp = (P - c["p"]) * c["vd"]
    assert np.abs(dp).max() < 1e-4 * R
    assert dp.min() > -1e-9 * R  # never worse than the brute force: it is the maximum
    unique = c["p"] - c["second"] > 1e-3 / c["vd"]
    assert unique.mean() > 0.8
    assert np.linalg.norm(B - c["b"], axis=1)[unique].max() < 1e-3 * R
    # every answer is on the hemisphere
    assert np.abs(np.linalg.norm(B, axis=1) - R).max() < 1e-9 * R
    assert B[:, 2].min() >= 0
    # the sample exercises the floor, and the floor takes B* off the O-D-A plane
    on_floor = c["b"][:, 2] < 1e-7 * R
    assert on_floor.mean() > 0.15
    normal = np.cross(c["D"], c["A"])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True).clip(1e-300)
    off_plane = np.abs((c["b"] * normal).sum(1)) > 1e-3 * R
    assert (on_floor & off_plane).sum() > 50
    # ... and every speed ratio is present, with the attacker faster, equal and slower
    r = c["va"] / c["vd"]
    assert (r < 0.9).sum() > 100 and (r == 1).sum() > 100 and (r > 1.1).sum() > 100


def test_float32_close_to_float64(brute_cases):
    c = brute_cases
    R = c["R"]
    args = (c["D"], c["A"], c["va"], c["vd"])
    B32, P32 = optimal_breach_point(*(torch.tensor(x, dtype=torch.float32) for x in args[:2]), R,
                                    *(torch.tensor(x, dtype=torch.float32) for x in args[2:]))
    assert B32.dtype == torch.float32 and P32.dtype == torch.float32
    dp = (P32.double().numpy() - c["p"]) * c["vd"]
    assert np.abs(dp).max() < 1e-4 * R
    # nearly collinear O, D, A (1e-7 off) are collinear in float32: a whole circle of maximisers
    unique = (c["p"] - c["second"] > 1e-2 / c["vd"]) & (c["family"] != 3)
    assert unique.sum() > 700
    assert np.linalg.norm(B32.double().numpy() - c["b"], axis=1)[unique].max() < 1e-3 * R


def _ring_max(D, A, va, vd, R=1.0, n=200001):
    th = torch.linspace(0, 2 * math.pi, n, dtype=F64)
    ring = R * torch.stack([th.cos(), th.sin(), torch.zeros_like(th)], -1)
    vals = (ring - D).norm(dim=-1) / vd - (ring - A).norm(dim=-1) / va
    return float(vals.max())


def _upper_arc_max(D, A, va, vd, R=1.0, n=200001):
    """Max of P over the upper half of the great circle through O, D, A."""
    e1 = A / A.norm()
    e2 = D - (D @ e1) * e1
    e2 = e2 / e2.norm()
    th = torch.linspace(0, 2 * math.pi, n, dtype=F64)
    pts = R * (th.cos()[:, None] * e1 + th.sin()[:, None] * e2)
    pts = pts[pts[:, 2] >= 0]
    return float(((pts - D).norm(dim=-1) / vd - (pts - A).norm(dim=-1) / va).max())


@pytest.mark.parametrize("va", [0.6, 1.0, 1.7])
def test_floor_binds_explicit(va):
    """Low attacker, defender high on the far side: the plane's maximum is below ground, the
    answer lies on the ground ring and beats every point of the plane's upper arc (by little:
    1e-6 to 2e-3 here)."""
    R = 1.0
    cases = [
        ((-0.2, 0.1, 0.8), (2.0, 0.0, 0.05)),
        ((-0.5, -0.3, 0.6), (1.2, 0.5, 0.0)),
        ((0.1, -0.6, 0.7), (-0.3, 3.0, 0.3)),
    ]
    for d, a in cases:
        D, A = torch.tensor(d, dtype=F64), torch.tensor(a, dtype=F64)
        B, P = optimal_breach_point(D, A, R, va, 1.0)
        assert float(B[2]) == 0.0
        assert abs(float(B.norm()) - R) < 1e-12
        assert float(P) == pytest.approx(_ring_max(D, A, va, 1.0), abs=1e-9)
        assert float(P) > _upper_arc_max(D, A, va, 1.0) + 5e-7  # so B* is off that arc


def _random_hemisphere(n, gen):
    v = torch.randn(n, 3, dtype=F64, generator=gen)
    v[:, 2] = v[:, 2].abs()
    return v / v.norm(dim=-1, keepdim=True)


def test_degenerate_inputs_no_nan():
    R = 1.0
    cases = [
        ((0, 0, 0), (0, 0, 2)),  # D at the centre, A straight above
        ((0, 0, 0.5), (0, 0, 2)),  # collinear vertical
        ((0.5, 0, 0), (2, 0, 0)),  # collinear horizontal, same side
        ((-0.5, 0, 0), (2, 0, 0)),  # collinear, opposite sides
        ((0.3, 0.3, 0.3), (1.5, 1.5, 1.5)),  # collinear oblique
        ((0, 0, 0), (0, 0, 0)),  # both at the centre
        ((0.3, 0, 0), (0, 0, 0)),  # attacker at the centre
        ((0.2, 0.2, 0), (1.0, 0, 0)),  # attacker on the dome
        ((0, 0, 0.5), (0, 0, 0.7)),  # attacker inside
        ((1.5, 0, 0), (0, 3, 0)),  # defender outside
        ((0.4, 0.2, 0.1), (0.4, 0.2, 0.1)),  # same point
    ]
    gen = torch.Generator().manual_seed(0)
    probe = R * _random_hemisphere(20000, gen)
    for d, a in cases:
        for va in (0.5, 1.0, 2.0):
            for dtype in (F64, torch.float32):
                D, A = torch.tensor(d, dtype=dtype), torch.tensor(a, dtype=dtype)
                B, P = optimal_breach_point(D, A, R, va, 1.0)
                assert torch.isfinite(B).all() and torch.isfinite(P)
                assert abs(float(B.norm()) - R) < 1e-5 and float(B[2]) >= 0
                vals = (probe - D.double()).norm(dim=-1) - (probe - A.double()).norm(dim=-1) / va
                assert float(P) >= float(vals.max()) - 1e-5
                assert float(P) == pytest.approx(
                    float((B.double() - D.double()).norm() - (B.double() - A.double()).norm() / va), abs=1e-5)


def test_broadcasting_and_shapes():
    gen = torch.Generator().manual_seed(1)
    k, n, m = 3, 4, 5
    d = 0.5 * _random_hemisphere(k * n, gen).reshape(k, n, 3).float()
    a = 2.0 * _random_hemisphere(k * m, gen).reshape(k, m, 3).float()
    vd = torch.rand(k, n, 1, generator=gen) * 0.2 + 0.3
    B, P = optimal_breach_point(d.unsqueeze(2), a.unsqueeze(1), 1.0, 0.3, vd)
    assert B.shape == (k, n, m, 3) and P.shape == (k, n, m)
    # same as one pair at a time
    for i, j, l in [(0, 0, 0), (2, 3, 4), (1, 2, 0)]:
        b1, p1 = optimal_breach_point(d[i, j], a[i, l], 1.0, 0.3, float(vd[i, j, 0]))
        assert torch.allclose(B[i, j, l], b1, atol=1e-5) and torch.allclose(P[i, j, l], p1, atol=1e-5)
    # empty batch
    B0, P0 = optimal_breach_point(torch.zeros(0, 3), torch.zeros(0, 3))
    assert B0.shape == (0, 3) and P0.shape == (0,)
    # the radius scales everything
    B2, P2 = optimal_breach_point(3 * d.unsqueeze(2).double(), 3 * a.unsqueeze(1).double(), 3.0, 0.3, vd.double())
    assert torch.allclose(B2, 3 * B.double(), atol=1e-4) and torch.allclose(P2, 3 * P.double(), atol=1e-4)


def test_environment_sized_batch_runs():
    """Reset-sized work (all pairs of 50 v 50 in 32 environments) in float32, finite."""
    gen = torch.Generator().manual_seed(2)
    d = (0.2 + 0.6 * torch.rand(32, 50, 1, generator=gen)) * _random_hemisphere(1600, gen).reshape(32, 50, 3).float()
    a = (2 + torch.rand(32, 50, 1, generator=gen)) * _random_hemisphere(1600, gen).reshape(32, 50, 3).float()
    B, P = optimal_breach_point(d.unsqueeze(2), a.unsqueeze(1), 1.0, 0.3, 0.4)
    assert torch.isfinite(B).all() and torch.isfinite(P).all()
    assert (B.norm(dim=-1) - 1).abs().max() < 1e-5


def test_directions_winner_and_line_point():
    gen = torch.Generator().manual_seed(3)
    D = 0.7 * torch.rand(500, 1, generator=gen, dtype=F64) * _random_hemisphere(500, gen)
    A = (1.2 + torch.rand(500, 1, generator=gen, dtype=F64)) * _random_hemisphere(500, gen)
    ua, b = attacker_nash_direction(D, A, 1.0, 1.0, 0.8)
    ud, b2 = defender_nash_direction(D, A, 1.0, 1.0, 0.8)
    assert torch.equal(b, b2)
    assert torch.allclose(ua.norm(dim=-1), torch.ones(500, dtype=F64))
    assert torch.allclose(ua, (b - A) / (b - A).norm(dim=-1, keepdim=True))
    assert torch.allclose(ud, (b - D) / (b - D).norm(dim=-1, keepdim=True))
    _, P = optimal_breach_point(D, A, 1.0, 1.0, 0.8)
    assert torch.equal(winner(D, A, 1.0, 1.0, 0.8), torch.sign(P).long())
    L = line_hemisphere_intersection(D, A, 1.0)
    assert torch.allclose(L.norm(dim=-1), torch.ones(500, dtype=F64))
    assert (L[:, 2] >= 0).all()
    # on the segment from A to D
    s = ((L - A) * (D - A)).sum(-1) / ((D - A) ** 2).sum(-1)
    assert ((s > 0) & (s < 1)).all()
    assert torch.allclose(A + s[:, None] * (D - A), L, atol=1e-12)


# ----------------------------------------------------------------- the paper's claims


def _configs(seed, n, ratio_lo=0.5, ratio_hi=2.0, low_frac=0.4):
    gen = torch.Generator().manual_seed(seed)
    D = (0.05 + 0.9 * torch.rand(n, 1, generator=gen, dtype=F64)) * _random_hemisphere(n, gen)
    a_dir = _random_hemisphere(n, gen)
    low = torch.rand(n, generator=gen) < low_frac
    a_dir[low, 2] *= 0.1  # low attackers: the floor binds more often
    a_dir = a_dir / a_dir.norm(dim=-1, keepdim=True)
    A = (1.1 + 2 * torch.rand(n, 1, generator=gen, dtype=F64)) * a_dir
    ratio = torch.exp(torch.empty(n, dtype=F64).uniform_(math.log(ratio_lo), math.log(ratio_hi), generator=gen))
    return D, A, ratio, torch.ones(n, dtype=F64)


def test_theorem2_fixed_point_system():
    """Theorem 2's system holds at B* exactly when the floor does not bind and B* is visible
    from A; with the paper's phi_A' = arctan(s / |x0|) only when angle AOD <= 90 degrees (with
    atan2 for every angle). B* hidden behind the dome happens only for v_A > v_D."""
    R = 1.0
    D, A, va, vd = _configs(10, 6000, low_frac=0.3)
    B, _ = optimal_breach_point(D, A, R, va, vd)
    a = D.norm(dim=-1)
    dh = D / a[:, None]
    x0 = (A * dh).sum(-1)
    s = (A - x0[:, None] * dh).norm(dim=-1)
    r_a = A.norm(dim=-1)
    v = va / vd  # the paper's v, with the defender's speed 1
    theta = torch.acos(((B * dh).sum(-1) / R).clamp(-1, 1))
    cos_beta = a * v * torch.sin(theta) / torch.sqrt(a**2 + R**2 - 2 * a * R * torch.cos(theta))
    beta = torch.acos(cos_beta.clamp(-1, 1))

    def residual(phi):
        return (theta - (phi - beta + torch.acos((R * torch.cos(beta) / r_a).clamp(-1, 1)))).abs()

    res_paper = residual(torch.atan(s / x0.abs()))
    res_atan2 = residual(torch.atan2(s, x0))
    floor = B[:, 2] < 1e-12
    visible = ((A - B) * B).sum(-1) > 0
    ok = ~floor & visible
    assert ok.sum() > 3000
    assert res_atan2[ok].max() < 1e-9
    assert res_paper[ok & (x0 >= 0)].max() < 1e-9
    assert res_paper[ok & (x0 < 0)].min() > 1e-3  # wrong on the far side of the defender
    assert (~visible).sum() > 10 and (res_atan2[~visible & ~floor].min() > 1e-6)
    assert not (~visible & (va < vd)).any()  # hidden only with a faster attacker
    assert (floor & (res_atan2 > 1e-3)).sum() > 0.9 * floor.sum()  # off the plane: n/a


def test_theorem2_picks_the_wrong_mode_for_a_faster_attacker():
    """With v_A > v_D the arc can hold two local maxima. Here the global one lies behind the
    dome as seen from A, where the system has no solution, and the system's only solution
    among the stationary points is the lesser maximum next to A."""
    R, va, vd = 1.0, 2.0, 1.0
    D = torch.tensor([0.6, 0.0, 0.0], dtype=F64)
    A = 1.05 * torch.tensor([math.cos(0.1), math.sin(0.1), 0.0], dtype=F64)
    th = torch.linspace(1e-4, math.pi - 1e-4, 200001, dtype=F64)
    pts = R * torch.stack([th.cos(), th.sin(), torch.zeros_like(th)], -1)
    vals = (pts - D).norm(dim=-1) / vd - (pts - A).norm(dim=-1) / va
    d = vals[1:] - vals[:-1]
    stat = ((d[1:] * d[:-1]) < 0).nonzero().squeeze(-1) + 1  # max, min, max
    assert len(stat) == 3 and vals[stat[0]] < vals[stat[2]] and vals[stat[1]] < vals[stat[0]]
    a, v, r_a = float(D.norm()), va / vd, float(A.norm())
    x0 = float(A @ D) / a
    s_ = float((A - x0 * D / a).norm())
    t = th[stat]
    beta = torch.acos((a * v * torch.sin(t) / torch.sqrt(a**2 + R**2 - 2 * a * R * torch.cos(t))).clamp(-1, 1))
    res = (t - (math.atan2(s_, x0) - beta + torch.acos(R * torch.cos(beta) / r_a))).abs()
    assert res[0] < 1e-4 and res[1] > 1e-2 and res[2] > 1e-2
    assert float((A - pts[stat[2]]) @ pts[stat[2]]) < 0  # the global maximum is hidden from A
    B, P = optimal_breach_point(D, A, R, va, vd)
    assert float(P) == pytest.approx(float(vals.max()), abs=1e-8)
    assert float((B - pts[stat[2]]).norm()) < 1e-3


def _straight_nash(D, A, va, vd, R, frac):
    B, P = optimal_breach_point(D, A, R, va, vd)
    t_end = torch.minimum((B - A).norm(dim=-1) / va, (B - D).norm(dim=-1) / vd)
    ua = (B - A) / (B - A).norm(dim=-1, keepdim=True)
    ud = (B - D) / (B - D).norm(dim=-1, keepdim=True)
    moved, gain = [], []
    for f in frac:
        t = f * t_end
        Bt, Pt = optimal_breach_point(D + (vd * t)[:, None] * ud, A + (va * t)[:, None] * ua, R, va, vd)
        moved.append((Bt - B).norm(dim=-1))
        gain.append(Pt - P)
    return B, P, torch.stack(moved, 1), torch.stack(gain, 1)


def test_theorem3_stability():
    """B* stays put under Nash play while the attacker is ahead (P > 0) and not faster;
    it moves once the defender, ahead (P < 0), gets close to B*; with a faster attacker it can
    move even when the attacker is ahead. The value never drops (B* stays feasible)."""
    R = 1.0
    D, A, va, vd = _configs(11, 3000)
    B, P, moved, gain = _straight_nash(D, A, va, vd, R, [0.25, 0.5, 0.9, 0.99])
    floor = B[:, 2] < 1e-12
    stay = moved < 1e-6
    assert (gain > -1e-9).all()
    slow_ahead = (P > 1e-6) & (va < vd)
    assert slow_ahead.sum() > 300 and (slow_ahead & floor).sum() > 50
    assert stay[slow_ahead].all()  # holds, floor or not
    behind = P < -1e-6
    assert stay[behind, 0].double().mean() > 0.9  # early on it still holds ...
    assert stay[behind, 3].double().mean() < 0.05  # ... not near the end
    assert (gain[behind, 3] > 1e-6).double().mean() > 0.9  # the attacker would gain by re-planning
    fast_ahead = (P > 1e-6) & (va > vd)
    assert 0.05 < 1 - stay[fast_ahead, 3].double().mean() < 0.6


@pytest.mark.parametrize("va,vd,holds", [(1.0, 0.8, False), (0.8, 1.0, True), (1.0, 1.0, True)])
def test_theorem3_at_zero_payoff(va, vd, holds):
    """Attackers on the zero-payoff surface (both reach B* together, as in Section V-A): B*
    stays put if v_A <= v_D; with v_A > v_D (the paper's 1.0 vs 0.8) it moves before the end."""
    R = 1.0
    D = torch.tensor([0.2, 0.2, 0.0], dtype=F64)
    pts, mask = zero_payoff_surface(D, R, va, vd, n_directions=200)
    A = pts[mask]
    _, P, moved, _ = _straight_nash(D.expand_as(A), A, va, vd, R, [0.5, 0.95])
    assert P.abs().max() < 1e-8
    if holds:
        assert (moved < 1e-6).all()
    else:
        assert (moved[:, 1] > 1e-3).double().mean() > 0.9


def test_sign_of_payoff_predicts_the_winner():
    """Open-loop Nash play (simulate_duel): the arrival times are |AB*|/v_A and |DB*|/v_D, so
    P* is their difference. With capture radius eps the attacker wins iff P* > eps / v_D when
    v_A <= v_D; P* < 0 loses for the attacker unless its straight line to B* cuts through the
    dome (possible only when v_A > v_D), which breaches earlier."""
    R, eps = 1.0, 0.02
    D, A, _, _ = _configs(12, 1500, low_frac=0.2)
    for va, vd in [(0.8, 1.0), (1.0, 1.0), (1.0, 0.8), (1.5, 1.0)]:
        r = simulate_duel(D, A, R, va, vd, dt=0.05, capture_radius=eps)
        B, P = r.breach_point, r.payoff
        assert torch.allclose(r.attacker_time, (B - A).norm(dim=-1) / va, atol=1e-9)
        assert torch.allclose(r.defender_time, (B - D).norm(dim=-1) / vd, atol=1e-9)
        assert torch.allclose(r.defender_time - r.attacker_time, P, atol=1e-9)
        facing = ((A - B) * B).sum(-1)  # > 0: A above the tangent plane at B*, B* visible
        hidden = facing < 0
        early = r.breach_time < r.attacker_time - 1e-6
        clear = facing.abs() > 1e-3  # grazing lines touch the dome within the breach tolerance
        assert torch.equal(hidden[clear], early[clear])
        assert not (r.attacker_wins & (P < 0) & ~hidden).any()
        if va <= vd:
            assert not hidden.any()
            margin = P * vd / eps
            assert torch.equal(r.attacker_wins[(margin - 1).abs() > 1e-6], (margin > 1)[(margin - 1).abs() > 1e-6])
        else:
            assert hidden.any() and (r.attacker_wins & (P < 0)).any()


def test_closed_loop_nash_depends_on_speed_ratio():
    """Both re-plan every step: with v_A < v_D the open-loop prediction holds; with v_A > v_D
    the attacker, re-planning as the defender nears B*, wins even from P* < 0."""
    R, eps = 1.0, 0.02
    D, A, _, _ = _configs(13, 120, low_frac=0.2)
    slow = simulate_duel(D, A, R, 0.8, 1.0, dt=0.02, capture_radius=eps, replan=True)
    P = slow.payoff
    assert (P < 0).sum() > 20
    assert not slow.attacker_wins[P < 0].any()
    assert slow.attacker_wins[P > 2 * eps].all()
    fast = simulate_duel(D, A, R, 1.0, 0.8, dt=0.02, capture_radius=eps, replan=True)
    P = fast.payoff
    assert (P < 0).sum() > 10
    assert fast.attacker_wins[P < 0].double().mean() > 0.8


def test_unilateral_deviations():
    """Theorem 1 in simulation. Attacker off B* ("offset") against a defender that flies to the
    attacker's actual breach point: its time margin is never better than P*. A defender that
    flies to the line-hemisphere point never wins where the Nash defender loses. The earliest
    interception on the attacker's path beats the Nash defender only when v_A > v_D."""
    R, eps = 1.0, 0.02
    D, A, _, _ = _configs(14, 1500, low_frac=0.2)
    for va, vd in [(0.8, 1.0), (1.0, 0.8)]:
        nash = simulate_duel(D, A, R, va, vd, dt=0.05, capture_radius=eps)
        off = simulate_duel(D, A, R, va, vd, defender_policy="attacker_aim", attacker_policy="offset",
                            dt=0.05, capture_radius=eps, generator=torch.Generator().manual_seed(0))
        assert ((off.attacker_aim - nash.breach_point).norm(dim=-1) > 1e-3).all()
        assert (off.defender_time - off.attacker_time <= nash.payoff + 1e-9).all()
        line = simulate_duel(D, A, R, va, vd, defender_policy="line", dt=0.05, capture_radius=eps)
        assert not (~line.attacker_wins & nash.attacker_wins).any()
    for va, vd, faster in [(0.8, 1.0, False), (1.0, 1.0, False), (2.0, 1.0, True)]:
        nash = simulate_duel(D, A, R, va, vd, dt=0.05, capture_radius=eps)
        icpt = simulate_duel(D, A, R, va, vd, defender_policy="intercept", dt=0.05, capture_radius=eps)
        assert not (icpt.attacker_wins & ~nash.attacker_wins).any()
        better = ~icpt.attacker_wins & nash.attacker_wins
        assert (better.sum() > 10) if faster else not better.any()


@pytest.mark.parametrize("va,vd", [(1.0, 0.8), (0.8, 1.0), (1.0, 1.0), (3.0, 1.0), (0.3, 1.0)])
def test_theorem4_zero_payoff_surface(va, vd):
    """For every speed ratio, each ray from the origin crosses the zero-payoff set exactly once,
    below R + v_A (|D| + R) / v_D: the attacker's winning region is bounded and star-shaped,
    attacker inside, defender outside. With the defender on the ground (the paper's figure) the
    floor never binds on it and the surface is one of revolution about OD."""
    R = 1.0
    D = torch.tensor([0.2, 0.2, 0.0], dtype=F64)
    pts, mask = zero_payoff_surface(D, R, va, vd, n_directions=400)
    assert mask.all()
    r = pts.norm(dim=-1)
    assert (r > R).all() and (r <= R + va * (float(D.norm()) + R) / vd + 1e-6).all()
    De = D.expand_as(pts)
    B, P = optimal_breach_point(De, pts, R, va, vd)
    assert P.abs().max() < 1e-7
    assert (optimal_breach_point(De, pts * (1 - 1e-4), R, va, vd)[1] > 0).all()
    assert (optimal_breach_point(De, pts * (1 + 1e-4), R, va, vd)[1] < 0).all()
    u = pts[:50] / r[:50, None]
    rs = torch.linspace(R, 1.5 * float(r.max()), 300, dtype=F64)
    Pr = optimal_breach_point(D, rs[:, None, None] * u, R, va, vd)[1]
    assert (Pr[1:] < Pr[:-1]).all()  # strictly decreasing along each ray
    assert (B[:, 2] > 1e-9).double().mean() > 0.99
    # surface of revolution about OD: rotate the directions about the axis
    ang = torch.acos((pts @ (D / D.norm())) / r)
    w = 1.234
    k = D / D.norm()
    u2 = (pts / r[:, None]) * math.cos(w) + torch.linalg.cross(k.expand_as(pts), pts / r[:, None]) * math.sin(w) \
        + k * ((pts / r[:, None]) @ k)[:, None] * (1 - math.cos(w))
    keep = u2[:, 2] >= 0
    p2, _ = zero_payoff_surface(D, R, va, vd, directions=u2[keep])
    assert torch.allclose(p2.norm(dim=-1), r[keep], atol=1e-7)
    assert torch.allclose(torch.acos((p2 @ k) / p2.norm(dim=-1)), ang[keep], atol=1e-7)


def test_theorem4_revolution_broken_by_the_floor():
    """With the defender above the ground the floor binds for some attackers on the surface,
    and there the surface is not one of revolution about OD (points where it does not bind
    still agree)."""
    R, va, vd = 1.0, 1.0, 0.8
    D = torch.tensor([0.2, 0.2, 0.5], dtype=F64)
    pts, mask = zero_payoff_surface(D, R, va, vd, n_directions=600)
    assert mask.all()
    B, _ = optimal_breach_point(D.expand_as(pts), pts, R, va, vd)
    floor = B[:, 2] < 1e-12
    assert 0.1 < floor.double().mean() < 0.9
    gen = torch.Generator().manual_seed(0)
    w = torch.rand(len(pts), generator=gen, dtype=F64) * 2 * math.pi
    u = pts / pts.norm(dim=-1, keepdim=True)
    k = (D / D.norm()).expand_as(u)
    u2 = u * torch.cos(w)[:, None] + torch.linalg.cross(k, u) * torch.sin(w)[:, None] \
        + k * (k * u).sum(-1, keepdim=True) * (1 - torch.cos(w))[:, None]
    keep = u2[:, 2] >= 0
    p2, m2 = zero_payoff_surface(D, R, va, vd, directions=u2[keep])
    assert m2.all()
    B2, _ = optimal_breach_point(D.expand_as(p2), p2, R, va, vd)
    free = ~floor[keep] & (B2[:, 2] > 1e-12)
    dr = (p2.norm(dim=-1) - pts[keep].norm(dim=-1)).abs()
    assert dr[free].max() < 1e-7
    assert dr[~free].max() > 0.05


def test_simulate_duel_paths_and_policies():
    R = 1.0
    D = torch.tensor([[0.3, -0.2, 0.4], [0.0, 0.5, 0.1]], dtype=F64)
    A = torch.tensor([[2.0, 1.0, 0.5], [-1.5, 2.0, 1.0]], dtype=F64)
    r = simulate_duel(D, A, R, 1.0, 0.8, dt=0.01, record=True)
    assert r.attacker_path.shape == (len(r.times), 2, 3)
    # straight lines at full speed: the positions at time t
    t = r.times[5]
    ua = (r.breach_point - A) / (r.breach_point - A).norm(dim=-1, keepdim=True)
    assert torch.allclose(r.attacker_path[5], A + t * ua, atol=1e-12)
    for dp in ("nash", "attacker_aim", "line", "intercept", "pursuit"):
        out = simulate_duel(D, A, R, 1.0, 0.8, defender_policy=dp, dt=0.02)
        assert torch.isfinite(out.attacker_time).all()
        assert (torch.isfinite(out.breach_time) | torch.isfinite(out.intercept_time)).all()
    with pytest.raises(ValueError):
        simulate_duel(D, A, defender_policy="nope")

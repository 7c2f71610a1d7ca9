"""Nash equilibrium of the one-on-one perimeter-defense game (Section II of the paper).

A defender D (inside) and an attacker A (outside) play on the hemisphere
H_R = {|x| = R, z >= 0} centred at the origin, with the ground at z = 0. The temporal payoff of
a breach point B on H_R is

    P(B) = |D - B| / v_D - |A - B| / v_A          (seconds),

P > 0: the attacker gets to B first and wins; P < 0: the defender does. The attacker picks
B* = argmax_B P(B); the Nash strategies are straight flights at full speed to B*
(Theorem 1). Everything here is batched torch over leading dimensions; lengths are in the
units of ``radius``, speeds in those units per second, times in seconds.

How the maximisation is done (docs/nash.md has the derivation and the measured accuracy):

* Stationary points of P on the sphere lie on the great circle through O, D, A (Theorem 2's
  reduction), and every local maximum on the sphere lies on the arc of that circle from A's
  radial projection to D's antipode (the "between arc"). The global maximum over the sphere
  is the maximum over that arc, a 1D problem.
* If that maximum is below the ground the floor binds, and the optimum over H_R lies on the
  ground ring z = 0 (the only other candidates would be interior local maxima, and there are
  none when the arc has a single mode). The ring problem is the same 1D problem with both
  points projected on the ground plane and their heights added to the constants.
* Each 1D problem is solved by safeguarded Newton (Newton inside a shrinking bracket that
  falls back to bisection), from one start when v_A <= v_D (the arc then has a single local
  maximum: measured, see docs) and from both ends of the arc when the attacker is faster
  (two local maxima occur, e.g. an attacker skimming the dome above its defender).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import torch

Tensor = torch.Tensor
Speed = float | Tensor

__all__ = [
    "DuelResult",
    "attacker_nash_direction",
    "defender_nash_direction",
    "line_hemisphere_intersection",
    "optimal_breach_point",
    "payoff",
    "simulate_duel",
    "winner",
    "zero_payoff_surface",
]


# ----------------------------------------------------------------------------- helpers


def _dtypes(*xs) -> tuple[torch.dtype, torch.dtype]:
    """(dtype of the results, dtype the work is done in) for tensors and numbers ``xs``."""
    dts = [x.dtype for x in xs if isinstance(x, Tensor)]
    out = dts[0] if dts else torch.get_default_dtype()
    for d in dts[1:]:
        out = torch.promote_types(out, d)
    if not out.is_floating_point:
        out = torch.get_default_dtype()
    # half types are too coarse for the Newton steps near the optimum
    work = torch.float64 if out == torch.float64 else torch.float32
    return out, work


def _shape_of(x) -> tuple[int, ...]:
    return tuple(x.shape) if isinstance(x, Tensor) else ()


def _flat(v: Speed, shape, n: int, dtype, device) -> float | Tensor:
    """A per-pair number as a Python float, or as a flat (n,) tensor over the batch shape."""
    if isinstance(v, Tensor):
        if v.numel() == 1:
            return float(v.reshape(()))
        return v.to(device=device, dtype=dtype).broadcast_to(shape).reshape(n).contiguous()
    return float(v)


def _rows(v, idx: Tensor):
    """Rows ``idx`` of a flat tensor, a tuple of them, or a float (left as it is)."""
    if isinstance(v, tuple):
        return tuple(x.index_select(0, idx) for x in v)
    return v.index_select(0, idx) if isinstance(v, Tensor) else v


def _put(full: Tensor, idx: Tensor | None, part: Tensor) -> Tensor:
    return part if idx is None else full.index_copy(0, idx, part)


def _dot(u, v) -> Tensor:
    return torch.addcmul(torch.addcmul(u[0] * v[0], u[1], v[1]), u[2], v[2])


def _sub_scaled(u, alpha: Tensor, v):
    """u - alpha * v, componentwise."""
    return tuple(torch.addcmul(ui, alpha, vi, value=-1.0) for ui, vi in zip(u, v))


def _unit(x: Tensor, tiny: float = 1e-12) -> Tensor:
    """x / |x| over the last dimension; zero where |x| <= tiny."""
    n = torch.linalg.vector_norm(x, dim=-1, keepdim=True)
    return x / n.clamp_min(tiny) * (n > tiny)


def _fix_rows(vec, bad: Tensor, make) -> tuple:
    """Replace the rows ``bad`` of the component vector ``vec`` by ``make(rows)`` (k, 3)."""
    ib = bad.nonzero().squeeze(-1)
    new = make(ib)
    return tuple(c.index_copy(0, ib, new[:, j].contiguous()) for j, c in enumerate(vec))


# ------------------------------------------------------------------- the 1D problem


@dataclass
class _Arc:
    """The 1D problem on a unit circle through the breach point, all fields (N,):

        g(t) = sqrt(cD + kc cos t + ks sin t) - lam sqrt(eA + s4 sin^2(t / 2)),  t in [0, delta],
        B(t) = cos t e1 + sin t e2,

    that is |D - B| - lam |A - B| in radii, with A's projection on the circle at t = 0 and
    D's antipode at t = delta (kc = 2 rho cos delta, ks = 2 rho sin delta, rho the distance of
    D's projection from the centre, s4 = 4 sigma for A's); cD and eA absorb the heights of D
    and A over the circle's plane. kc2, ks2 are kc / 2, ks / 2."""

    delta: Tensor
    cD: Tensor
    kc: Tensor
    ks: Tensor
    kc2: Tensor
    ks2: Tensor
    eA: Tensor
    s4: Tensor
    sig: Tensor
    e1: tuple
    e2: tuple

    def rows(self, idx: Tensor) -> _Arc:
        return _Arc(**{f: _rows(getattr(self, f), idx) for f in self.__dataclass_fields__})


def _make_arc(delta, d_par, d_perp, cD, sig, eA, e1, e2) -> _Arc:
    kc2, ks2 = -d_par, d_perp  # rho cos(delta), rho sin(delta)
    return _Arc(delta=delta, cD=cD, kc=2.0 * kc2, ks=2.0 * ks2, kc2=kc2, ks2=ks2, eA=eA,
                s4=4.0 * sig, sig=sig, e1=e1, e2=e2)


def _arc_eval(a: _Arc, lam, t: Tensor) -> tuple[Tensor, tuple]:
    """g(t) (N,) and the point B(t) as components (x, y, z), each (N,)."""
    h, hc = torch.sin(0.5 * t), torch.cos(0.5 * t)
    h2 = h * h
    c, s = (h2 * -2.0).add_(1.0), h.mul_(hc).mul_(2.0)
    d_d = torch.addcmul(a.cD, a.kc, c).addcmul_(a.ks, s).clamp_min_(0.0).sqrt_()
    d_a = h2.mul_(a.s4).add_(a.eA).clamp_min_(0.0).sqrt_()
    g = d_d.addcmul_(lam, d_a, value=-1.0) if isinstance(lam, Tensor) else d_d.add_(d_a, alpha=-lam)
    return g, tuple(torch.addcmul(c * u, s, w) for u, w in zip(a.e1, a.e2))


def _arc_argmax(a: _Arc, lam, t0: Tensor, tol: float, max_iter: int = 60) -> Tensor:
    """A local maximiser of g on [0, delta]: Newton on g' = 0 inside a bracket.

    g'(0) >= 0 >= g'(delta) always (A's projection and D's antipode end the arc), so the
    bracket [lo, hi] with g'(lo) >= 0 >= g'(hi) starts as the whole arc and always holds a local
    maximum. The ascent step g' / max(-g'', |g'| / half-width) is Newton's where g is concave
    and the Newton step stays in the bracket, a bisection otherwise. Rows whose step is below
    ``tol`` are dropped from the work."""
    out = t0
    t, lo, hi = t0.clone(), torch.zeros_like(t0), a.delta.clone()
    t_newton = _newton_tol(tol)
    idx = None
    for it in range(max_iter):
        # in place wherever a buffer is free again: the cost is memory traffic
        hc = t * 0.5
        h = torch.sin(hc)
        hc.cos_()
        h2 = h * h
        s = h.mul_(hc).mul_(2.0)  # sin t
        c = (h2 * -2.0).add_(1.0)  # cos t
        dd2 = torch.addcmul(a.cD, a.kc, c).addcmul_(a.ks, s)  # |DB|^2
        i_d = dd2.clamp_min(1e-30).rsqrt_()
        gd1 = (a.ks2 * c).addcmul_(a.kc2, s, value=-1.0).mul_(i_d)  # d|DB|/dt
        gd2 = dd2.sub_(a.cD).mul_(-0.5).addcmul_(gd1, gd1, value=-1.0).mul_(i_d)
        i_a = h2.mul_(a.s4).add_(a.eA).clamp_min_(1e-30).rsqrt_()  # 1 / |AB|
        ga1 = (a.sig * s).mul_(i_a)  # d|AB|/dt
        ga2 = c.mul_(a.sig).addcmul_(ga1, ga1, value=-1.0).mul_(i_a)
        if isinstance(lam, Tensor):
            g1, g2 = gd1.addcmul_(lam, ga1, value=-1.0), gd2.addcmul_(lam, ga2, value=-1.0)
        else:
            g1, g2 = gd1.add_(ga1, alpha=-lam), gd2.add_(ga2, alpha=-lam)
        up = torch.sign(g1).add_(1.0).mul_(0.5)  # 1 where g' > 0: t is the new lower end
        lo.lerp_(t, up)
        hi.lerp_(t, up.neg_().add_(1.0))
        half = (hi - lo).mul_(0.5).clamp_min_(1e-30)
        cap = g1.abs().div_(half)
        den = torch.maximum(g2.neg_(), cap)
        # after a Newton step (den > cap) the error left is O(step^2), so a step of about
        # sqrt(tol) is enough there; after a bisection it is the step itself
        w = (den - cap).sign_().mul_(1.0 / t_newton - 1.0 / tol).add_(1.0 / tol)
        step = g1.div_(den.clamp_min_(1e-30))
        t.add_(step)
        score = step.abs_().mul_(w)  # > 1: still moving
        if float(score.amax()) <= 1.0:
            break
        if it > 0:
            moving = score > 1.0
            n_moving = int(moving.sum())
            if n_moving < 0.5 * moving.numel():
                out = _put(out, idx, t)
                keep = moving.nonzero().squeeze(-1)
                idx = keep if idx is None else idx.index_select(0, keep)
                a, lam = a.rows(keep), _rows(lam, keep)
                t, lo, hi = (x.index_select(0, keep) for x in (t, lo, hi))
    return _put(out, idx, t)


def _arc_start(a: _Arc, lam) -> Tensor:
    """One start for Newton: the optimum of a model of g near t = 0, a line of g's slope there
    for |DB| and the exact hyperbola sqrt(eA + sigma u^2), u = 2 sin(t / 2), for |AB|."""
    m = a.ks2 * torch.addcmul(a.cD, a.kc, torch.ones_like(a.cD)).clamp_min_(1e-30).rsqrt_()
    den = (lam * lam * a.sig - m * m).mul_(a.sig).clamp_min_(1e-30)
    u = (m * a.eA.sqrt()).mul_(den.rsqrt_())
    t = torch.asin((0.5 * u).clamp_(max=1.0)).mul_(2.0)
    # not at t = 0 itself: with D in A's direction g'(0) = 0 there, and its sign is rounding
    return torch.minimum(torch.maximum(t, 0.01 * a.delta), 0.9 * a.delta)


def _pick(better: Tensor, new, old):
    """Per row, ``new`` where ``better`` else ``old``: tensors or tuples of them."""
    if isinstance(new, tuple):
        return tuple(torch.where(better, n, o) for n, o in zip(new, old))
    return torch.where(better, new, old)


def _two_mode_candidates(a: _Arc, lam, g: Tensor, B: tuple, tol: float):
    """For rows with two modes: Newton from both ends of the arc as well as the first result.

    Returns (g, B) of the best of the three and (g, B) of the best one above the ground
    (g = -inf where none is): each end's Newton path stays in its own mode."""
    cands = [(g, B)]
    for t0 in (torch.zeros_like(a.delta), a.delta):
        cands.append(_arc_eval(a, lam, _arc_argmax(a, lam, t0, tol)))
    best, valid = None, None
    for gs, bs in cands:
        gv = torch.where(bs[2] >= -_Z_TOL, gs, torch.full_like(gs, -math.inf))
        if best is None:
            best, valid = (gs, bs), (gv, bs)
            continue
        better = gs > best[0]
        best = (_pick(better, gs, best[0]), _pick(better, bs, best[1]))
        better = gv > valid[0]
        valid = (_pick(better, gv, valid[0]), _pick(better, bs, valid[1]))
    return best, valid


def _solve_arc(a: _Arc, lam, two, tol: float):
    """(g, B) of the maximum of g over the arc (B as components), and for the rows with two
    modes (``two``: a bool, or (N,) bool) (rows, g, B) of the best mode above the ground (None
    if there are no such rows; rows None: all of them)."""
    g, B = _arc_eval(a, lam, _arc_argmax(a, lam, _arc_start(a, lam), tol))
    if isinstance(two, Tensor):
        two = two if int(two.sum()) > 0 else False
    if two is False:
        return g, B, None
    if two is True:
        (g, B), (vg, vB) = _two_mode_candidates(a, lam, g, B, tol)
        return g, B, (None, vg, vB)
    rows = two.nonzero().squeeze(-1)
    (bg, bB), (vg, vB) = _two_mode_candidates(a.rows(rows), _rows(lam, rows),
                                              g.index_select(0, rows), _rows(B, rows), tol)
    return (g.index_copy(0, rows, bg), tuple(c.index_copy(0, rows, x) for c, x in zip(B, bB)),
            (rows, vg, vB))


_Z_TOL = 1e-12  # a breach point this far below the ground (in radii) is rounding


def _newton_tol(tol: float) -> float:
    """Step below which a row stops after a Newton step, for a bisection tolerance ``tol``.

    The error left after a Newton step is about K step^2, K = |g3 / (2 g2)| with g2, g3 the
    2nd and 3rd derivatives, which is large only for an attacker within ~1e-3 R of the dome.
    float32 (tol 1e-4): 1e-3; float64 (tol 1e-10): 1e-7."""
    return 1e-3 if tol >= 1e-6 else 1e-7


def _great_circle_arc(D: tuple, A: tuple, tiny: float) -> _Arc:
    """The between arc of the great circle through O, D, A (unit radius).

    Where O, D, A are collinear to rounding the plane is taken vertical, with the arc on its
    upper side: the problem is then symmetric about OA and that side holds the highest of the
    maximisers."""
    eps = torch.finfo(D[0].dtype).eps
    sig = _dot(A, A).sqrt_()
    rho = _dot(D, D).sqrt_()
    inv = 1.0 / sig.clamp_min(tiny)
    a_hat = tuple(c * inv for c in A)
    if float(sig.amin()) <= tiny:  # attacker at the centre: its term is constant, take D's antipode
        deg = sig <= tiny
        def alt(ib):
            d = torch.stack([c.index_select(0, ib) for c in D], -1)
            ex = torch.zeros_like(d)
            ex[:, 0] = 1.0
            return torch.where(torch.linalg.vector_norm(d, dim=-1, keepdim=True) > tiny, -_unit(d), ex)
        a_hat = _fix_rows(a_hat, deg, alt)
    d_par = _dot(D, a_hat)
    w = tuple((d_par * ac).sub_(dc) for dc, ac in zip(D, a_hat))  # -(D's part normal to A)
    d_perp = _dot(w, w).sqrt_()
    gap = torch.add(d_perp, rho, alpha=-1e-3)  # < 0: nearly collinear
    if float(gap.amin()) < 0:  # project those again, to be orthogonal to rounding
        ic = (gap < 0).nonzero().squeeze(-1)
        wc, ac = _rows(w, ic), _rows(a_hat, ic)
        wc = _sub_scaled(wc, _dot(wc, ac), ac)
        w = tuple(c.index_copy(0, ic, x) for c, x in zip(w, wc))
        d_perp = d_perp.index_copy(0, ic, _dot(wc, wc).sqrt_())
    inv = 1.0 / d_perp.clamp_min(tiny)
    e2 = tuple(c * inv for c in w)
    gap = torch.add(d_perp, rho, alpha=-64.0 * eps)
    if float(gap.amin()) <= tiny:  # O, D, A collinear: every plane through them holds a maximiser
        bad = gap <= tiny
        def up(ib):
            a = torch.stack([c.index_select(0, ib) for c in a_hat], -1)
            ez = torch.zeros_like(a)
            ez[:, 2] = 1.0
            ex = torch.zeros_like(a)
            ex[:, 0] = 1.0
            v = ez - a[:, 2:3] * a
            v = torch.where(torch.linalg.vector_norm(v, dim=-1, keepdim=True) > 1e-3, v, ex - a[:, 0:1] * a)
            return _unit(v)
        e2 = _fix_rows(e2, bad, up)
        d_perp = torch.where(bad, torch.zeros_like(d_perp), d_perp)
    delta = torch.atan2(d_perp, -d_par)
    return _make_arc(delta, d_par, d_perp, 1.0 + rho * rho, sig, (sig - 1.0) ** 2, a_hat, e2)


def _ground_ring_arc(D: tuple, A: tuple, tiny: float) -> _Arc:
    """The between arc of the ground ring z = 0 (unit radius), for the horizontal projections."""
    sig = torch.hypot(A[0], A[1])
    rho2 = D[0] * D[0] + D[1] * D[1]
    inv = 1.0 / sig.clamp_min(tiny)
    ax, ay = A[0] * inv, A[1] * inv
    if float(sig.amin()) <= tiny:  # attacker straight above the centre: all ring points as near
        deg = sig <= tiny
        rho = rho2.sqrt()
        ok = rho > tiny
        ir = 1.0 / rho.clamp_min(tiny)
        ax = torch.where(deg, torch.where(ok, -D[0] * ir, torch.ones_like(ax)), ax)
        ay = torch.where(deg, torch.where(ok, -D[1] * ir, torch.zeros_like(ay)), ay)
    d_par = D[0] * ax + D[1] * ay
    cross = ax * D[1] - ay * D[0]  # D's signed part along (-ay, ax)
    cross = cross * (cross.abs() > 64.0 * torch.finfo(cross.dtype).eps * rho2.sqrt())
    sign = 1.0 - 2.0 * (cross > 0).to(cross.dtype)  # e2 points away from D's side
    zero = torch.zeros_like(ax)
    e2 = (-ay * sign, ax * sign, zero)
    d_perp = cross.abs()
    delta = torch.atan2(d_perp, -d_par)
    return _make_arc(delta, d_par, d_perp, 1.0 + rho2 + D[2] * D[2], sig,
                     (sig - 1.0) ** 2 + A[2] * A[2], (ax, ay, zero), e2)


_CHUNK = 1 << 16  # rows per pass: keeps the ~20 work arrays of a pass in the L2 cache


def _components(x: Tensor, batch, n: int, dtype, R: float) -> tuple:
    """x (..., 3) as three contiguous (n,) rows over the batch, divided by R."""
    # components first: broadcasting then copies from contiguous memory, not stride 3
    comps = x.to(dtype).movedim(-1, 0)
    comps = (comps / R if R != 1.0 else comps).contiguous()
    return tuple(c.broadcast_to(batch).reshape(n) for c in comps)


def _solve_rows(D: tuple, A: tuple, lam, out_b: Tensor, out_g: Tensor) -> None:
    """Write B* (N, 3) and g* = P* v_D / R (N,) for rows given as components in radii."""
    f64 = D[0].dtype == torch.float64
    tiny = 1e-30 if f64 else 1e-20
    # step (rad) below which a bisecting row stops
    tol = 1e-10 if f64 else 1e-4
    two = (lam < 1.0) if isinstance(lam, Tensor) else bool(lam < 1.0)

    arc = _great_circle_arc(D, A, tiny)
    g, B, modes = _solve_arc(arc, lam, two, tol)
    if float(B[2].amin()) < -_Z_TOL:  # the sphere's maximum is below the ground somewhere
        rows = (B[2] < -_Z_TOL).nonzero().squeeze(-1)
        ring = _ground_ring_arc(_rows(D, rows), _rows(A, rows), tiny)
        two_r = two.index_select(0, rows) if isinstance(two, Tensor) else two
        gr, Bs, _ = _solve_arc(ring, _rows(lam, rows), two_r, tol)
        Bs = (Bs[0], Bs[1], torch.zeros_like(Bs[2]))
        if modes is not None:  # with two modes, the other circle mode may be above ground
            m_rows, vg, vB = modes
            if m_rows is not None:
                vg = torch.full_like(g, -math.inf).index_copy(0, m_rows, vg)
                vB = tuple(torch.zeros_like(g).index_copy(0, m_rows, c) for c in vB)
            vgs, vBs = vg.index_select(0, rows), _rows(vB, rows)
            use_circle = vgs > gr
            Bs = _pick(use_circle, vBs, Bs)
            gr = _pick(use_circle, vgs, gr)
        B = tuple(c.index_copy(0, rows, x) for c, x in zip(B, Bs))
        g = g.index_copy(0, rows, gr)
    out_g.copy_(g)
    for j in range(3):
        out_b[:, j] = B[j]
    out_b[:, 2].clamp_(min=0.0)


# ------------------------------------------------------------------------ public API


@torch.no_grad()
def optimal_breach_point(
    defender: Tensor,
    attacker: Tensor,
    radius: float = 1.0,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
) -> tuple[Tensor, Tensor]:
    """The attacker's optimal breach point B* and the value of the game.

    Args:
        defender: D, (..., 3) positions (inside the hemisphere for the game to make sense).
        attacker: A, (..., 3) positions (outside), broadcastable against ``defender``.
        radius: R of the hemisphere {|x| = R, z >= 0}.
        attacker_speed, defender_speed: v_A, v_D > 0, floats or tensors broadcastable against
            the batch shape (...).

    Returns:
        breach_point: (..., 3), the B on the hemisphere that maximises
            P(B) = |D - B| / v_D - |A - B| / v_A;
        payoff: (...), that maximum in seconds (P > 0: the attacker wins, P < 0: the defender).

    Both come in the promoted floating dtype of the inputs; the work is done in float64 for
    float64 inputs and in float32 otherwise. Degenerate inputs (O, D, A collinear, D or A at the
    centre, an attacker straight above) give one of the maximisers, never NaN. Not
    differentiable (runs under no_grad).
    """
    defender = torch.as_tensor(defender)
    attacker = torch.as_tensor(attacker, device=defender.device)
    out_dtype, work = _dtypes(defender, attacker, attacker_speed, defender_speed)
    device = defender.device
    batch = torch.broadcast_shapes(defender.shape[:-1], attacker.shape[:-1],
                                   _shape_of(attacker_speed), _shape_of(defender_speed))
    n = math.prod(batch)
    R = float(radius)
    D = _components(defender, batch, n, work, R)  # in radii
    A = _components(attacker, batch, n, work, R)
    va = _flat(attacker_speed, batch, n, work, device)
    vd = _flat(defender_speed, batch, n, work, device)
    lam = vd / va  # g = |D - B| - lam |A - B| = P v_D / R
    B = torch.empty(n, 3, dtype=work, device=device)
    g = torch.empty(n, dtype=work, device=device)
    for i in range(0, n, _CHUNK):
        sl = slice(i, min(n, i + _CHUNK))
        _solve_rows(tuple(c[sl] for c in D), tuple(c[sl] for c in A),
                    lam[sl] if isinstance(lam, Tensor) else lam, B[sl], g[sl])
    P = g * (R / vd)
    if R != 1.0:
        B = B * R
    return B.reshape(batch + (3,)).to(out_dtype), P.reshape(batch).to(out_dtype)


def payoff(
    defender: Tensor,
    attacker: Tensor,
    breach_point: Tensor,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
) -> Tensor:
    """P(B) = |D - B| / v_D - |A - B| / v_A (seconds) for given points, (..., 3) each -> (...)."""
    d = torch.linalg.vector_norm(defender - breach_point, dim=-1)
    a = torch.linalg.vector_norm(attacker - breach_point, dim=-1)
    return d / defender_speed - a / attacker_speed


def attacker_nash_direction(
    defender: Tensor,
    attacker: Tensor,
    radius: float = 1.0,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
) -> tuple[Tensor, Tensor]:
    """The attacker's Nash heading: the unit vector (..., 3) from A to B* (zero where A is at
    B*), and B* (..., 3)."""
    b, _ = optimal_breach_point(defender, attacker, radius, attacker_speed, defender_speed)
    return _unit(b - attacker), b


def defender_nash_direction(
    defender: Tensor,
    attacker: Tensor,
    radius: float = 1.0,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
) -> tuple[Tensor, Tensor]:
    """The defender's Nash heading: the unit vector (..., 3) from D to B* (zero where D is at
    B*), and B* (..., 3)."""
    b, _ = optimal_breach_point(defender, attacker, radius, attacker_speed, defender_speed)
    return _unit(b - defender), b


def winner(
    defender: Tensor,
    attacker: Tensor,
    radius: float = 1.0,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
    atol: float = 0.0,
) -> Tensor:
    """Who wins under Nash play, from the sign of the value: int64 (...), +1 the attacker
    (P* > atol), -1 the defender (P* < -atol), 0 a tie (both at B* together)."""
    _, p = optimal_breach_point(defender, attacker, radius, attacker_speed, defender_speed)
    return (p > atol).long() - (p < -atol).long()


def line_hemisphere_intersection(defender: Tensor, attacker: Tensor, radius: float = 1.0) -> Tensor:
    """Where the attacker-defender line crosses the hemisphere, (..., 3).

    The point A + s (D - A) with |.| = R and the smallest s >= 0: for A outside and D inside,
    where the segment from the attacker to the defender enters the dome (it stays above
    ground, as both ends do). This is the aim of the defender in setting (2) of the paper's
    Section V-A. Where the ray from A through D misses the sphere (or D = A), A's radial
    projection on the hemisphere is returned instead.
    """
    A, D = torch.broadcast_tensors(torch.as_tensor(attacker), torch.as_tensor(defender))
    R = float(radius)
    u = D - A
    uu = (u * u).sum(-1)
    au = (A * u).sum(-1)
    c = (A * A).sum(-1) - R * R
    disc = au * au - uu * c
    root = disc.clamp_min(0.0).sqrt()
    safe = uu.clamp_min(torch.finfo(uu.dtype).tiny)
    s_lo = (-au - root) / safe
    s_hi = (-au + root) / safe
    s = torch.where(s_lo >= 0, s_lo, s_hi)
    hit = (disc >= 0) & (uu > 0) & (s >= 0)
    point = A + s.unsqueeze(-1) * u
    radial = A.clone()
    radial[..., 2] = radial[..., 2].clamp_min(0.0)
    radial = R * _unit(radial)
    point = torch.where((hit & (point[..., 2] >= 0)).unsqueeze(-1), point, radial)
    return point


@torch.no_grad()
def zero_payoff_surface(
    defender: Tensor,
    radius: float = 1.0,
    attacker_speed: float = 1.0,
    defender_speed: float = 1.0,
    n_directions: int = 4096,
    r_max: float | None = None,
    directions: Tensor | None = None,
    tol: float | None = None,
) -> tuple[Tensor, Tensor]:
    """The zero-payoff surface of Theorem 4: attacker positions A with max_B P(D, A, B) = 0.

    Along each ray A = r u from the origin (u a unit vector with u_z >= 0) the value is
    strictly decreasing in r for r > R, because every |A - B| grows with r there; it is > 0
    at r = R (the attacker is on the dome) and < 0 beyond R + v_A (|D| + R) / v_D. So each ray
    crosses the surface exactly once, and bisection finds the crossing.

    Args:
        defender: D, (3,) (or broadcastable against the directions), inside the hemisphere.
        n_directions: directions of a Fibonacci lattice over the upper half of the unit
            sphere, from the horizon (u_z = 0) to the zenith; ignored if ``directions`` is given.
        r_max: outer end of the search on each ray; by default the bound above.
        directions: (..., 3) unit vectors to use instead (for example a regular grid of
            azimuth and elevation for a surface plot).
        tol: bisection stops when the bracket is this narrow (default 1e-9 R, 1e-6 R in
            float32).

    Returns:
        points: (M, 3), or (..., 3) for given directions, on the surface (NaN where no root);
        mask: (M,) or (...), True where the ray has a root in [R, r_max].
    Inside the surface (between it and the dome) the attacker wins; outside it the defender.
    """
    D = torch.as_tensor(defender)
    if directions is None:
        dtype = D.dtype if D.is_floating_point() else torch.get_default_dtype()
        i = torch.arange(n_directions, dtype=torch.float64)
        z = i / max(n_directions - 1, 1)
        phi = i * math.pi * (3.0 - math.sqrt(5.0))
        rr = torch.sqrt((1.0 - z * z).clamp_min(0.0))
        directions = torch.stack([rr * torch.cos(phi), rr * torch.sin(phi), z], -1).to(dtype)
    u = _unit(torch.as_tensor(directions, device=D.device))
    dtype = torch.promote_types(u.dtype, D.dtype) if D.is_floating_point() else u.dtype
    u, D = u.to(dtype), D.to(dtype)
    R = float(radius)
    if r_max is None:
        d_norm = float(torch.linalg.vector_norm(D, dim=-1).max())
        r_max = (R + attacker_speed * (d_norm + R) / defender_speed) * (1 + 1e-6) + 1e-9 * R
    if tol is None:
        tol = (1e-9 if dtype == torch.float64 else 1e-6) * R

    def value(r):
        return optimal_breach_point(D, r.unsqueeze(-1) * u, R, attacker_speed, defender_speed)[1]

    lo = torch.full(u.shape[:-1], R, dtype=dtype, device=u.device)
    hi = torch.full_like(lo, float(r_max))
    mask = (value(lo) > 0) & (value(hi) < 0)
    while float((hi - lo).max()) > tol:
        mid = 0.5 * (lo + hi)
        pos = value(mid) > 0
        lo, hi = torch.where(pos, mid, lo), torch.where(pos, hi, mid)
    r = 0.5 * (lo + hi)
    points = torch.where(mask.unsqueeze(-1), r.unsqueeze(-1) * u, torch.full_like(u, math.nan))
    return points, mask


@dataclass
class DuelResult:
    """What :func:`simulate_duel` measured. Times in seconds from the start, ``inf`` where the
    event did not happen before ``t_max``; shapes (...) or (..., 3) of the batch."""

    breach_point: Tensor
    """B*, the optimal breach point at the start."""
    payoff: Tensor
    """P(B*) at the start: the value of the game, the predicted time margin of the attacker."""
    attacker_aim: Tensor
    """Where the attacker flew at the start (B* for "nash")."""
    defender_aim: Tensor
    """Where the defender flew at the start."""
    attacker_time: Tensor
    """When the attacker reached its aim point (with ``replan``: its current aim)."""
    defender_time: Tensor
    """When the defender reached its aim point."""
    breach_time: Tensor
    """When the attacker first touched the hemisphere (|A| <= R)."""
    intercept_time: Tensor
    """When the two first came within ``capture_radius`` of each other."""
    attacker_wins: Tensor
    """bool: the attacker touched the hemisphere before it was intercepted."""
    times: Tensor | None = None
    """(T + 1,) sample times, with ``record=True``."""
    attacker_path: Tensor | None = None
    """(T + 1, ..., 3) attacker positions, with ``record=True``."""
    defender_path: Tensor | None = None
    """(T + 1, ..., 3) defender positions, with ``record=True``."""


def _first_entry(p0: Tensor, w: Tensor, r) -> Tensor:
    """Smallest s in [0, 1] with |p0 + s w| <= r, (...); inf where there is none."""
    a = (w * w).sum(-1)
    b = (p0 * w).sum(-1)
    c = (p0 * p0).sum(-1) - r * r
    disc = b * b - a * c
    s = (-b - disc.clamp_min(0.0).sqrt()) / a.clamp_min(torch.finfo(a.dtype).tiny)
    hit = (disc >= 0) & (b < 0) & (s <= 1.0) & (a > 0)
    s = torch.where(hit, s.clamp_min(0.0), torch.full_like(s, math.inf))
    return torch.where(c <= 0, torch.zeros_like(s), s)


def _capture_fraction(A, A1, fa, D, D1, fd, eps) -> Tensor:
    """First fraction of a step at which |A - D| <= eps, (...); inf if none. Over the step the
    attacker moves linearly from A to A1 during the fraction fa, then waits (D likewise), so
    the relative motion is linear on [0, f1], [f1, f2] and [f2, 1]."""
    f1, f2 = torch.minimum(fa, fd), torch.maximum(fa, fd)
    cuts = [torch.zeros_like(fa), f1, f2, torch.ones_like(fa)]

    def rel(f):
        pa = A + (A1 - A) * (torch.minimum(f, fa) / fa.clamp_min(1e-30)).unsqueeze(-1)
        pd = D + (D1 - D) * (torch.minimum(f, fd) / fd.clamp_min(1e-30)).unsqueeze(-1)
        return pa - pd

    hit = torch.full_like(fa, math.inf)
    for f_lo, f_hi in itertools.pairwise(cuts):
        p0 = rel(f_lo)
        s = _first_entry(p0, rel(f_hi) - p0, eps)
        hit = torch.minimum(hit, torch.where(torch.isfinite(s), f_lo + s * (f_hi - f_lo), hit))
    return hit


def _interception_point(D: Tensor, A: Tensor, aim: Tensor, vd: Tensor, va: Tensor) -> Tensor:
    """The first point X = A + s v_A u (0 <= s <= |aim - A| / v_A) of the attacker's straight
    flight to ``aim`` with |X - D| <= v_D s: the earliest interception; ``aim`` if none."""
    to = aim - A
    u = _unit(to)
    w = A - D
    # f(s) = |w + s v_A u|^2 - (v_D s)^2 = qa s^2 + 2 qb s + qc, and f(0) = qc >= 0
    qa = va * va - vd * vd
    qb = va * (w * u).sum(-1)
    qc = (w * w).sum(-1)
    disc = qb * qb - qa * qc
    root = disc.clamp_min(0.0).sqrt()
    inf = torch.full_like(qc, math.inf)
    linear = qa.abs() <= 1e-12 * (va * va)
    qa_safe = torch.where(linear, torch.ones_like(qa), qa)
    cands = [(-qb - root) / qa_safe, (-qb + root) / qa_safe]
    cands = [torch.where(linear, inf, c) for c in cands]
    cands.append(torch.where(linear & (qb < 0), -qc / (2 * qb).clamp(max=-1e-300), inf))
    s_end = torch.linalg.vector_norm(to, dim=-1) / va
    s = inf
    for c in cands:
        s = torch.minimum(s, torch.where((c >= 0) & (c <= s_end) & (disc >= 0), c, inf))
    hit = torch.isfinite(s)
    point = A + (va * torch.where(hit, s, torch.zeros_like(s))).unsqueeze(-1) * u
    return torch.where(hit.unsqueeze(-1), point, aim)


def _offset_point(b: Tensor, angle: float, radius: float, generator) -> Tensor:
    """B* moved by ``angle`` (rad) along the sphere in a random tangent direction, kept above
    the ground by mirroring."""
    noise = torch.randn(b.shape, generator=generator, dtype=b.dtype, device=b.device)
    n = _unit(b)
    tangent = _unit(noise - (noise * n).sum(-1, keepdim=True) * n)
    p = math.cos(angle) * b + math.sin(angle) * radius * tangent
    p[..., 2] = p[..., 2].abs()
    return p


@torch.no_grad()
def simulate_duel(
    defender: Tensor,
    attacker: Tensor,
    radius: float = 1.0,
    attacker_speed: Speed = 1.0,
    defender_speed: Speed = 1.0,
    defender_policy: Literal["nash", "attacker_aim", "line", "intercept", "pursuit"] = "nash",
    attacker_policy: Literal["nash", "offset"] = "nash",
    dt: float = 0.01,
    capture_radius: float = 0.05,
    t_max: float | None = None,
    replan: bool | Literal["attacker", "defender", "both"] = False,
    attacker_offset: float = 0.1,
    generator: torch.Generator | None = None,
    record: bool = False,
) -> DuelResult:
    """A batched one-on-one duel with first-order kinematics and no wind.

    Both fly straight at full speed towards their aim point and stop there.

    Defender policies: "nash" aims at B* (computed from the positions); "attacker_aim" at
    the attacker's actual aim point (the paper's model, where the breach point is observable:
    the same as "nash" against a Nash attacker); "line" at :func:`line_hemisphere_intersection`
    (setting (2) of Section V-A); "intercept" at the first point of the attacker's straight
    path to its aim that the defender can reach no later than the attacker (its aim point if
    there is none); "pursuit" at the attacker's current position. Attacker policies: "nash"
    aims at B*; "offset" at B* moved ``attacker_offset`` radians along the sphere in a random
    direction, kept above ground (setting (3)).

    Aims are computed at the start. With ``replan`` ("attacker", "defender", "both", or True
    for both) that side's aims are recomputed from the current positions before every step
    (the offset attacker keeps its aim). Events are found exactly on each step's straight
    segments, so without re-planning the times do not depend on ``dt``; the motion goes on
    after an event until both have reached their aims (or ``t_max``), so that both arrival
    times are measured; an attacker whose straight line to B* cuts through the dome breaches
    where it first touches it.

    Args:
        defender, attacker: (..., 3) starting positions, broadcastable.
        attacker_speed, defender_speed: floats or (...) tensors.
        dt: step (s). capture_radius: epsilon (same units as ``radius``).
        t_max: default: long enough for any straight flight to the hemisphere.
        generator: for the offset directions.
        record: keep the paths.
    """
    D0, A0 = torch.broadcast_tensors(torch.as_tensor(defender), torch.as_tensor(attacker))
    dtype = D0.dtype if D0.is_floating_point() else torch.get_default_dtype()
    D, A = D0.to(dtype).clone(), A0.to(dtype).clone()
    batch = D.shape[:-1]

    def speed(v):
        return v.to(dtype).broadcast_to(batch) if isinstance(v, Tensor) else torch.full(
            batch, float(v), dtype=dtype, device=D.device)

    va, vd = speed(attacker_speed), speed(defender_speed)
    R = float(radius)
    b_star, p_star = optimal_breach_point(D, A, R, va, vd)
    if attacker_policy == "nash":
        a_aim = b_star.clone()
    elif attacker_policy == "offset":
        a_aim = _offset_point(b_star, attacker_offset, R, generator)
    else:
        raise ValueError(f"unknown attacker_policy {attacker_policy!r}")
    if replan is True:
        replan = "both"
    if replan not in (False, "attacker", "defender", "both"):
        raise ValueError(f"unknown replan {replan!r}")
    if defender_policy not in ("nash", "attacker_aim", "line", "intercept", "pursuit"):
        raise ValueError(f"unknown defender_policy {defender_policy!r}")

    def defender_aim(D, A, a_aim, b):
        if defender_policy == "nash":
            return b
        if defender_policy == "attacker_aim":
            return a_aim
        if defender_policy == "line":
            return line_hemisphere_intersection(D, A, R)
        if defender_policy == "intercept":
            return _interception_point(D, A, a_aim, vd, va)
        return A

    d_aim = defender_aim(D, A, a_aim, b_star).clone()
    result = {"breach_point": b_star, "payoff": p_star, "attacker_aim": a_aim.clone(),
              "defender_aim": d_aim.clone()}
    if t_max is None:
        t_max = float(((torch.linalg.vector_norm(A, dim=-1) + R) / va).max()
                      + (2 * R / vd).max()) + 10 * dt
    inf = torch.full(batch, math.inf, dtype=dtype, device=D.device)
    t_a, t_d, t_breach, t_catch = inf.clone(), inf.clone(), inf.clone(), inf.clone()
    times, a_path, d_path = [0.0], [A.clone()], [D.clone()]
    n_steps = math.ceil(t_max / dt)
    for k in range(n_steps):
        t = k * dt
        if replan and k > 0:
            b, _ = optimal_breach_point(D, A, R, va, vd)
            if replan in ("attacker", "both") and attacker_policy == "nash":
                a_aim = b
            if replan in ("defender", "both"):
                d_aim = defender_aim(D, A, a_aim, b)
        if defender_policy == "pursuit":
            d_aim = A
        # each moves for a fraction f of the step, then waits at its aim
        to_a, to_d = a_aim - A, d_aim - D
        la, ld = torch.linalg.vector_norm(to_a, dim=-1), torch.linalg.vector_norm(to_d, dim=-1)
        fa = (la / (va * dt)).clamp(max=1.0)
        fd = (ld / (vd * dt)).clamp(max=1.0)
        A1 = torch.where((fa < 1).unsqueeze(-1), a_aim, A + _unit(to_a) * (va * dt).unsqueeze(-1))
        D1 = torch.where((fd < 1).unsqueeze(-1), d_aim, D + _unit(to_d) * (vd * dt).unsqueeze(-1))
        # arrival: the first step on which the remaining distance fits
        t_a = torch.where(torch.isinf(t_a) & (fa < 1), t + fa * dt, t_a)
        if defender_policy != "pursuit":
            t_d = torch.where(torch.isinf(t_d) & (fd < 1), t + fd * dt, t_d)
        # breach: the attacker's segment over [0, fa] of the step
        s = _first_entry(A, A1 - A, R * (1 + 1e-9))
        t_breach = torch.where(torch.isinf(t_breach) & torch.isfinite(s), t + s * fa * dt, t_breach)
        hit = _capture_fraction(A, A1, fa, D, D1, fd, capture_radius)
        t_catch = torch.where(torch.isinf(t_catch) & torch.isfinite(hit), t + hit * dt, t_catch)
        A, D = A1, D1
        if record:
            times.append(t + dt)
            a_path.append(A.clone())
            d_path.append(D.clone())
        done = torch.isfinite(t_a) & (torch.isfinite(t_d) | (defender_policy == "pursuit"))
        if defender_policy == "pursuit":
            done = done & (torch.isfinite(t_breach) | torch.isfinite(t_catch))
        if not replan and bool(done.all()):
            break
        if replan and bool((done & (torch.isfinite(t_breach) | torch.isfinite(t_catch))).all()):
            break
    result.update(
        attacker_time=t_a, defender_time=t_d, breach_time=t_breach, intercept_time=t_catch,
        attacker_wins=t_breach < t_catch,
    )
    if record:
        result.update(times=torch.tensor(times, dtype=dtype), attacker_path=torch.stack(a_path),
                      defender_path=torch.stack(d_path))
    return DuelResult(**result)

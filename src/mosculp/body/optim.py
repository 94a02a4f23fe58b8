"""Batched L-BFGS: B independent problems solved side by side.

Stage 1 of the fit is one small problem per frame; one L-BFGS on their sum
would share one step length (the worst frame's) and one curvature history. Here
every problem keeps its own history and its own backtracking (Armijo) line
search, and each iteration costs exactly one batched loss+gradient evaluation:
a problem whose trial step fails the Armijo test stays put and retries the same
direction with a shorter step (quadratic interpolation) at the next iteration,
while the others move on. With B = 1 this is plain L-BFGS with backtracking.
"""
from __future__ import annotations

from typing import Callable

import torch


def lbfgs(loss_fn: Callable[[torch.Tensor], torch.Tensor], x0: torch.Tensor, iters: int, history: int = 10,
          c1: float = 1e-4, tol: float = 1e-7, progress=None) -> tuple[torch.Tensor, dict]:
    """Minimise B independent losses.

    - ``loss_fn``: (B, n) -> (B,) differentiable; problem b may only depend on row b.
    - ``x0``: (B, n) start. Returns (x (B, n), stats): iterations, evaluations,
      the summed loss after each iteration, initial/final summed loss and the final
      per-problem losses (B,).

    A problem stops once an accepted step lowers its loss by less than ``tol``
    (relative) or its step has shrunk below 1e-6 of the first; the loop ends when all
    have stopped or after ``iters`` iterations.
    """
    B, n = x0.shape
    x = x0.detach().clone()

    def evaluate(z):
        z = z.detach().requires_grad_()
        f = loss_fn(z)
        (g,) = torch.autograd.grad(f.sum(), z)
        return f.detach(), g.detach()

    f, g = evaluate(x)
    evals, hist_loss = 1, [float(f.sum())]
    S = x.new_zeros(history, B, n)
    Y = x.new_zeros(history, B, n)
    rho = x.new_zeros(history, B)
    count = torch.zeros(B, dtype=torch.long, device=x.device)           # pairs stored per problem
    active = torch.ones(B, dtype=torch.bool, device=x.device)
    retry = torch.zeros(B, dtype=torch.bool, device=x.device)            # keep d, shorter t
    d = torch.zeros_like(x)
    t = torch.ones(B, dtype=x.dtype, device=x.device)
    gd = torch.zeros(B, dtype=x.dtype, device=x.device)
    it = 0
    for it in range(1, iters + 1):
        fresh = active & ~retry
        if bool(fresh.any()):
            dn = -_two_loop(g, S, Y, rho, count, history)
            gdn = (g * dn).sum(-1)
            bad = gdn >= 0                                               # not a descent direction
            dn = torch.where(bad[:, None], -g * (1e-2 / g.norm(dim=-1).clamp_min(1e-12))[:, None], dn)
            gdn = (g * dn).sum(-1)
            d = torch.where(fresh[:, None], dn, d)
            gd = torch.where(fresh, gdn, gd)
            t = torch.where(fresh, torch.ones_like(t), t)
        trial = x + (t * active)[:, None] * d
        ft, gt = evaluate(trial)
        evals += 1
        ok = active & (ft <= f + c1 * t * gd) & torch.isfinite(ft)
        # accepted: update the curvature pairs (per problem ring buffer)
        s = trial - x
        y = gt - g
        sy = (s * y).sum(-1)
        upd = ok & (sy > 1e-12)
        slot = count % history
        bi = torch.arange(B, device=x.device)
        S[slot[upd], bi[upd]] = s[upd]
        Y[slot[upd], bi[upd]] = y[upd]
        rho[slot[upd], bi[upd]] = 1.0 / sy[upd]
        count = count + upd.long()
        rel = (f - ft) / f.abs().clamp_min(1e-12)
        x = torch.where(ok[:, None], trial, x)
        f = torch.where(ok, ft, f)
        g = torch.where(ok[:, None], gt, g)
        # rejected: retry the same direction, shorter (quadratic interpolation within [0.1, 0.5] t)
        tq = -gd * t * t / (2 * (ft - f - gd * t)).clamp_min(1e-30)
        tq = torch.where(torch.isfinite(tq), tq, 0.1 * t)
        t = torch.where(ok, t, torch.minimum(torch.maximum(tq, 0.1 * t), 0.5 * t))
        retry = active & ~ok
        active = active & ~(ok & (rel <= tol)) & ~(retry & (t < 1e-6))
        hist_loss.append(float(f.sum()))
        if progress:
            progress(it)
        if not bool(active.any()):
            break
    return x, {"iterations": it, "evaluations": evals, "loss_history": hist_loss,
               "initial_loss": hist_loss[0], "final_loss": hist_loss[-1], "final_losses": f}


def _two_loop(g, S, Y, rho, count, history):
    """L-BFGS two-loop recursion with a per-problem ring buffer of ``count`` pairs."""
    B = g.shape[0]
    if B == 1:
        return _two_loop_one(g, S, Y, rho, int(count[0]), history)
    q = g.clone()
    m = int(min(int(count.max()), history))
    bi = torch.arange(B, device=g.device)
    alpha = g.new_zeros(history, B)
    slots = []
    for k in range(m):                       # k = 0 newest
        valid = count > k
        slot = (count - 1 - k) % history
        slots.append((slot, valid))
        a = torch.where(valid, rho[slot, bi] * (S[slot, bi] * q).sum(-1), torch.zeros_like(q[:, 0]))
        alpha[k] = a
        q = q - a[:, None] * Y[slot, bi]
    first = 1e-2 / g.norm(dim=-1).clamp_min(1e-12)
    if m:
        s0 = (count - 1) % history
        sy = (S[s0, bi] * Y[s0, bi]).sum(-1)
        yy = (Y[s0, bi] ** 2).sum(-1)
        gamma = torch.where((count > 0) & (yy > 0), sy / yy.clamp_min(1e-30), first)
    else:
        gamma = first
    r = q * gamma[:, None]
    for k in range(m - 1, -1, -1):
        slot, valid = slots[k]
        beta = torch.where(valid, rho[slot, bi] * (Y[slot, bi] * r).sum(-1), torch.zeros_like(r[:, 0]))
        r = r + S[slot, bi] * (alpha[k] - beta)[:, None]
    return r


def _two_loop_one(g, S, Y, rho, count: int, history: int):
    """:func:`_two_loop` for one problem (stage 2's): the same recursion on (n,) views of the
    ring buffer, a dot product and an in-place update per pair instead of batched gathers
    (the batched form costs ~8 small tensor operations a pair, a third of a clip's solver time)."""
    q = g[0].clone()
    m = min(count, history)
    slots = [(count - 1 - k) % history for k in range(m)]            # newest first
    rh = rho[:, 0].tolist()
    alpha = []
    for sl in slots:
        a = rh[sl] * float(torch.dot(S[sl, 0], q))
        alpha.append(a)
        q.add_(Y[sl, 0], alpha=-a)
    yy = float(torch.dot(Y[slots[0], 0], Y[slots[0], 0])) if m else 0.0
    gamma = (float(torch.dot(S[slots[0], 0], Y[slots[0], 0])) / yy if yy > 0
             else 1e-2 / max(float(g.norm()), 1e-12))
    r = q.mul_(gamma)
    for sl, a in zip(reversed(slots), reversed(alpha)):
        beta = rh[sl] * float(torch.dot(Y[sl, 0], r))
        r.add_(S[sl, 0], alpha=a - beta)
    return r[None]

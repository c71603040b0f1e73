"""Bundle adjustment of one kinematic chain to its markers over many frames.

:func:`fit_chain` solves a :class:`calibration.chain.KinematicChain`'s globals ``G`` (joint
offsets, hinge axes, marker offsets) and per-frame rotations ``P`` together, by
Levenberg-Marquardt with the Schur complement (the per-frame blocks eliminated) and Cauchy
reweighting of the per-marker residuals; then re-seats frames that sit in a wrong basin of
the two-hinge ambiguity and fits again. :func:`refine_frames` solves the rotations alone,
the geometry held::

    P, G, cov, rms = fit_chain(chain, R0, p0, obs, seen, P0, G0, G_sigma, tpose)
    P, cost = refine_frames(chain, R0, p0, obs0, seen, P, G, tpose)
"""

from __future__ import annotations

import logging

import numpy as np

from .chain import KinematicChain, initial_rotations
from .rotations import right_jacobian

log = logging.getLogger(__name__)

__all__ = ["MARKER_SIGMA", "TPOSE_ROTATION_SIGMA", "fit_chain", "refine_frames"]

MARKER_SIGMA = 0.0005  # nominal marker residual (m) the residuals are scaled by
TPOSE_ROTATION_SIGMA = 0.05  # rad: how firmly the T-pose frames hold the rotations at zero
#: m: where along its own axis a hinge joint sits no marker can tell (any point of the axis turns the same way), and
#: a length's standard error that counted the 3 cm of the offsets' prior there would be millimetres of a slanted
#: finger's offset wandering on no evidence; anatomically the joint lies on the finger's line, within about half a
#: finger's width, which is what the prior says
_ALONG_AXIS_SIGMA = 0.005


def fit_chain(
    chain: KinematicChain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations=30, restarts=2
) -> tuple:
    """Bundle adjustment, then (``restarts`` times) the frames re-seated from the refined geometry (see :func:`_reseat`;
    the first time every frame is also tried the other way along the two-hinge ambiguity)."""
    P, G, cov, rms = _fit_once(chain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations)
    for attempt in range(restarts):
        Pn = _reseat(chain, R0, p0, obs, seen, P, G, tpose, swaps=attempt == 0)
        if Pn is None:
            break  # every frame sits in its basin
        P, G, cov, rms = _fit_once(chain, R0, p0, obs, seen, Pn, G0, Gprior_sigma, tpose, iterations, G_start=G)
    return P, G, cov, rms


#: Start angles (rad) for the hinges of a branch that fits badly: two hinges in a row (a finger's middle and end
#: joints) reach the same tip bent either way, and from one start a frame can settle in the wrong one.
_HINGE_STARTS = (-1.4, -0.7, 0.0, 0.7, 1.4)
#: Steps (rad) along that ambiguity, tried in every frame: the first hinge by d, the second by -2 d. A frame can sit
#: there with a small error once the geometry has bent to suit it, so the error alone does not find them all.
_HINGE_SWAPS = (-0.6, -0.3, 0.3, 0.6)


def _reseat(chain: KinematicChain, R0, p0, obs, seen, P, G, tpose, swaps=True):
    """New per-frame rotations, or None if no frame fits better: every frame re-initialised from the refined geometry
    and (``swaps``) moved along the two-hinge ambiguity, the frames whose branch fits badly (mean marker error above
    4x the median) also started from a grid of hinge angles (:func:`_hinge_starts`); per frame and branch the best
    fit is kept."""
    obs0 = np.where(seen[..., None], obs, 0.0)
    counts = np.stack([np.maximum(seen[:, m].sum(axis=1), 1) for _, m, _ in chain.branches], axis=1)

    def branch_errors(rows, P):
        """(rows, branches): the sum of each branch's marker errors."""
        e = np.where(seen[rows], np.linalg.norm(chain.predict(R0[rows], p0[rows], P, G) - obs0[rows], axis=-1), 0)
        return np.stack([e[:, m].sum(axis=1) for _, m, _ in chain.branches], axis=1)

    every = np.arange(P.shape[0])
    now = branch_errors(every, P)
    mean = now / counts
    bad = mean > max(0.0005, 4 * np.median(mean[mean > 0])) if (mean > 0).any() else np.zeros_like(mean, bool)
    swaps = swaps and any(len(h) >= 2 for _, _, h in chain.branches)
    if not (bad.any() or swaps):
        return None  # every frame sits in its basin
    Pi, _ = refine_frames(chain, R0, p0, obs0, seen, initial_rotations(chain, R0, p0, obs, seen, G, tpose), G, tpose)
    best, err = Pi, branch_errors(every, Pi)
    starts = [(every, _hinge_starts(chain, P, every, swap=True))] if swaps else []
    bad_rows = np.flatnonzero(bad.any(axis=1))
    starts.append((bad_rows, _hinge_starts(chain, P, bad_rows, swap=False)))
    for rows, Ps in starts:
        if not Ps.size:
            continue
        take = np.tile(rows, Ps.shape[0])
        # a few iterations tell the basins apart; the bundle adjustment that follows polishes the winners
        Ps_flat = Ps.reshape(-1, chain.np)
        Pr, _ = refine_frames(chain, R0[take], p0[take], obs0[take], seen[take], Ps_flat, G, tpose[take], iterations=4)
        ec = branch_errors(take, Pr).reshape(Ps.shape[0], rows.size, -1)
        Pr = Pr.reshape(Ps.shape)
        k = np.argmin(ec, axis=0)  # per frame and branch, the best start
        for b, (params, _, _) in enumerate(chain.branches):
            win = np.flatnonzero(ec[k[:, b], np.arange(rows.size), b] < err[rows, b])
            best[np.ix_(rows[win], params)] = Pr[k[win, b], win][:, params]
            err[rows[win], b] = ec[k[win, b], win, b]
    Pn = P.copy()
    changed = False
    for b, (params, _, _) in enumerate(chain.branches):
        better = np.flatnonzero(err[:, b] < now[:, b] - 1e-4)
        Pn[np.ix_(better, params)] = best[np.ix_(better, params)]
        changed |= better.size > 0
    return Pn if changed else None


def _hinge_starts(chain: KinematicChain, P, rows, swap: bool) -> np.ndarray:
    """(C, rows, np): ``P[rows]`` with every branch's first two hinges moved along their ambiguity (``swap``: the first
    by d, the second by -2 d, d in :data:`_HINGE_SWAPS`), or with all its hinges set to every combination of
    :data:`_HINGE_STARTS`. Empty if no branch has the hinges for it."""
    n_h = max(len(h) for _, _, h in chain.branches)
    if not rows.size or n_h < (2 if swap else 1):
        return np.zeros((0, rows.size, chain.np))
    if swap:
        steps = np.array(_HINGE_SWAPS)[:, None]
        Ps = np.repeat(P[rows][None], len(_HINGE_SWAPS), axis=0)
        for _, _, h in chain.branches:
            if len(h) >= 2:
                Ps[:, :, h[0]] += steps
                Ps[:, :, h[1]] -= 2 * steps
        return Ps
    combos = np.array(np.meshgrid(*[_HINGE_STARTS] * n_h, indexing="ij")).reshape(n_h, -1).T  # (C, n_h)
    Ps = np.repeat(P[rows][None], len(combos), axis=0)
    for _, _, h in chain.branches:
        Ps[:, :, h] = combos[:, None, : len(h)]
    return Ps


def refine_frames(chain: KinematicChain, R0, p0, obs0, seen, P, G, tpose, iterations=8):
    """Gauss-Newton on the per-frame rotations only (the geometry fixed), frame by frame in one batch."""
    N = P.shape[0]
    lam = np.full(N, 1e-3)
    wp = np.where(tpose, 1.0 / TPOSE_ROTATION_SIGMA**2, 0.0)

    def res(P):
        return np.where(seen[..., None], (chain.predict(R0, p0, P, G) - obs0) / MARKER_SIGMA, 0.0).reshape(N, -1)

    r = res(P)
    c = (r * r).sum(axis=1) + wp * (P * P).sum(axis=1)
    for _ in range(iterations):
        J = np.where(seen[..., None, None], _frame_jacobian(chain, R0, p0, P, G), 0.0).reshape(N, -1, chain.np)
        A = np.swapaxes(J, 1, 2) @ J + wp[:, None, None] * np.eye(chain.np)
        g = (np.swapaxes(J, 1, 2) @ r[..., None])[..., 0] + wp[:, None] * P
        A = A + (lam[:, None] * np.einsum("nii->ni", A) + 1e-9)[..., None] * np.eye(chain.np)
        Pn = P - np.linalg.solve(A, g[..., None])[..., 0]
        rn = res(Pn)
        cn = (rn * rn).sum(axis=1) + wp * (Pn * Pn).sum(axis=1)
        ok = cn < c
        P = np.where(ok[:, None], Pn, P)
        r = np.where(ok[:, None], rn, r)
        c = np.where(ok, cn, c)
        lam = np.where(ok, lam / 3, lam * 5)
    return P, c


def _fit_once(
    chain: KinematicChain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations=30, G_start=None
) -> tuple:
    """Levenberg-Marquardt with Schur complement and Cauchy reweighting. obs (N, M, 3), seen (N, M); the globals' priors
    are centred on G0, the search starts from ``G_start`` (default G0)."""
    N, M = seen.shape
    obs0 = np.where(seen[..., None], obs, 0.0)
    P, G = P0.copy(), (G0 if G_start is None else G_start).copy()
    finite = np.isfinite(Gprior_sigma)
    wprior_g = np.where(finite, 1.0 / np.where(finite, Gprior_sigma, 1.0) ** 2, 0.0)
    wprior_p = np.where(tpose, 1.0 / TPOSE_ROTATION_SIGMA**2, 0.0)  # (N,)

    def residual(P, G):
        return (chain.predict(R0, p0, P, G) - obs0) / MARKER_SIGMA  # (N, M, 3)

    def cost(r, w, P, G):
        prior = (wprior_g * (G - G0) ** 2).sum() + (_along_axis(chain, G, G0)[0] ** 2).sum()
        return float((w[..., None] * r * r).sum() + (wprior_p[:, None] * P * P).sum() + prior)

    def weights(r):
        e = np.linalg.norm(r, axis=-1) * MARKER_SIGMA
        med = np.median(e[seen]) if seen.any() else 0.0
        c = max(0.002, 4.0 * med)
        return np.where(seen, 1.0 / (1.0 + (e / c) ** 2), 0.0)

    mu = 1e-3
    r = residual(P, G)
    w = weights(r)
    current = cost(r, w, P, G)
    h = 1e-6
    for it in range(iterations):
        JP = _frame_jacobian(chain, R0, p0, P, G)
        JG = _jac_globals(chain, R0, p0, P, G, r, residual, h)
        A, Bm, C, gP, gG = _normal_equations(chain, JP, JG, w, r)
        ra, Ja = _along_axis(chain, G, G0)
        A += wprior_p[:, None, None] * np.eye(chain.np)
        C += np.diag(wprior_g) + Ja.T @ Ja
        gP += wprior_p[:, None] * P
        gG += wprior_g * (G - G0) + Ja.T @ ra
        improved = False
        for _ in range(8):
            Ad = A + (mu * np.einsum("nii->ni", A) + 1e-9)[..., None] * np.eye(chain.np)
            Cd = C + np.diag(mu * np.diag(C) + 1e-9)
            Ai = np.linalg.inv(Ad)  # small damped blocks: the inverse times B is cheaper than a solve with many columns
            AiB = Ai @ Bm
            Aig = (Ai @ gP[..., None])[..., 0]
            S = Cd - np.tensordot(Bm, AiB, axes=([0, 1], [0, 1]))
            rhs = -gG + np.tensordot(Bm, Aig, axes=([0, 1], [0, 1]))
            dG = np.linalg.lstsq(S, rhs, rcond=1e-12)[0]
            dP = -(Aig + AiB @ dG)
            Pn, Gn = P + dP, G + dG
            for k in range(len(chain.hinges)):  # the axes are directions: keep them unit
                Gn[chain.g_axis[k]] /= np.linalg.norm(Gn[chain.g_axis[k]])
            rn = residual(Pn, Gn)
            new = cost(rn, w, Pn, Gn)
            if new < current:
                P, G, r = Pn, Gn, rn
                mu = max(mu / 3, 1e-7)
                improved = True
                break
            mu *= 4
        w = weights(r)
        prev, current = current, cost(r, w, P, G)
        log.debug("%s it %d cost %.6g mu %.2g", chain.name, it, current, mu)
        if not improved or (it > 5 and abs(prev - current) < 1e-4 * max(prev, 1.0)):
            break
    # covariance of the globals: Schur complement without damping, scaled by the residual variance
    n_obs = 3 * int(w.sum())
    dof = max(n_obs - chain.np * N - chain.ng, 1)
    s2 = float((w[..., None] * r * r).sum()) / dof
    A0 = A + 1e-9 * np.eye(chain.np)
    S0 = C - np.tensordot(Bm, np.linalg.solve(A0, Bm), axes=([0, 1], [0, 1]))
    cov = np.linalg.pinv(S0, rcond=1e-14) * s2
    e = np.linalg.norm(r, axis=-1) * MARKER_SIGMA
    rms = float(np.sqrt((e[seen] ** 2).mean())) if seen.any() else float("nan")
    return P, G, cov, rms


def _along_axis(chain: KinematicChain, G, G0):
    """The prior on every hinge joint's place along its own axis (:data:`_ALONG_AXIS_SIGMA`): residuals (H,) and
    their Jacobian (H, ng)."""
    H = len(chain.hinges)
    r, J = np.zeros(H), np.zeros((H, chain.ng))
    for k, i in enumerate(chain.hinges):
        a = G[chain.g_axis[k]]
        n = np.linalg.norm(a)
        u, d = a / n, G[chain.g_off[i]] - G0[chain.g_off[i]]
        r[k] = u @ d / _ALONG_AXIS_SIGMA
        J[k, chain.g_off[i]] = u / _ALONG_AXIS_SIGMA
        J[k, chain.g_axis[k]] = (d - u * (u @ d)) / (n * _ALONG_AXIS_SIGMA)
    return r, J


def _jac_globals(chain: KinematicChain, R0, p0, P, G, r, residual, h) -> list[np.ndarray]:
    """d residual / d globals, marker by marker over the globals that move it (``chain.g_cols[k]``): (N, 3, len)
    each; analytic for the offsets and marker offsets (linear), numeric for the hinge axes."""
    Rw, _ = chain.frames(R0, p0, P, G)
    d_axis = {}
    for group in chain.axis_groups:  # axes of different fingers move disjoint markers: one evaluation for all
        for c in range(3):
            Gj = G.copy()
            Gj[[chain.g_axis[k][c] for k in group]] += h
            d = (residual(P, Gj) - r) / h
            for k in group:
                d_axis[k, c] = d
    out = []
    for k in range(r.shape[1]):
        i = int(chain.marker_bone[k])
        rot = [Rw[:, i]]  # the marker offset, then every joint on the way from the root: R_parent(i) o_i
        while i >= 0:
            rot.append(R0 if chain.parent[i] < 0 else Rw[:, chain.parent[i]])
            i = chain.parent[i]
        axes = [np.stack([d_axis[a, c][:, k] for c in range(3)], axis=-1) for a in chain.marker_hinges[k]]
        out.append(np.concatenate([np.concatenate(rot, axis=-1) / MARKER_SIGMA] + axes, axis=-1))
    return out


def _normal_equations(chain: KinematicChain, JP, JG, w, r):
    """The Gauss-Newton blocks: per-frame A (N, np, np), coupling B (N, np, ng), global C (ng, ng) and the gradients."""
    N = r.shape[0]
    JPw = JP * w[..., None, None]
    JPt = np.swapaxes(JPw.reshape(N, -1, chain.np), 1, 2)
    A = JPt @ JP.reshape(N, -1, chain.np)
    gP = (JPt @ r.reshape(N, -1, 1))[..., 0]
    B = np.zeros((N, chain.np, chain.ng))
    C = np.zeros((chain.ng, chain.ng))
    gG = np.zeros(chain.ng)
    for k, (cols, pc, Jk) in enumerate(zip(chain.g_cols, chain.p_cols, JG)):  # a marker touches only its own parameters
        Jw = (Jk * w[:, k, None, None]).reshape(-1, cols.size)
        C[np.ix_(cols, cols)] += Jw.T @ Jk.reshape(-1, cols.size)
        gG[cols] += Jw.T @ r[:, k].reshape(-1)
        B[:, pc[:, None], cols[None, :]] += np.swapaxes(JPw[:, k][..., pc], 1, 2) @ Jk
    return A, B, C, gP, gG


def _frame_jacobian(chain: KinematicChain, R0, p0, P, G) -> np.ndarray:
    """d residual (N, M, 3) / d per-frame parameters, analytic: turning bone i by w (in its frame) moves every marker
    it carries by (R_i w) x (x - joint_i)."""
    Rw, pw = chain.frames(R0, p0, P, G)
    mo = G[chain.g_mark]
    x = pw[:, chain.marker_bone] + (Rw[:, chain.marker_bone] @ mo[None, :, :, None])[..., 0]
    J = np.zeros(x.shape + (chain.np,))
    for i, kind in enumerate(chain.kinds):
        m = chain.carried[i]
        arm = x[:, m] - pw[:, i, None]
        j0 = chain.pslice[i].start
        if kind == "hinge":
            a = G[chain.g_axis[chain.hinges.index(i)]]
            W = (Rw[:, i] @ (a / (np.linalg.norm(a) * MARKER_SIGMA)))[..., None]  # (N, 3, 1)
        else:
            W = Rw[:, i] @ (right_jacobian(P[:, chain.pslice[i]]) / MARKER_SIGMA)
        for c in range(W.shape[-1]):
            J[..., j0 + c][:, m] = np.cross(W[:, None, :, c], arm)
    return J

"""Eigenvalues of diagonal-plus-rank-one matrices, batched: diag(δ) + z zᵀ.

The eigenvalues λ of diag(δ) + z zᵀ are the poles δ_i whose weight z_i² vanishes
(deflated) and the roots of the secular equation

    f(λ) = 1 + Σ_i z_i² / (δ_i − λ) = 0,

one root in each interval (δ_k, δ_{k+1}) between consecutive active poles and the last in
(δ_last, δ_last + ‖z‖²] (Golub 1973). f increases between poles, so every root is
bracketed. As in LAPACK's dlaed4, f at the interval's midpoint picks the half holding the
root, and a two-pole model with the other terms frozen at the midpoint gives the start;
here the other terms are then taken as a line through their value and slope at the
midpoint, and a few Newton steps on that model refine the start. The iteration is the
fixed-weight rational method of Bunch, Nielsen & Sorensen (1978), quadratically
convergent, with bisection when a step leaves the bracket or |f| stops falling between
model steps (toward a pole in log scale when the model puts the root closer to it than
it resolves).

Only eigenvalues are wanted, so the differences δ_i − λ are formed directly: rounding
them perturbs each pole by at most u·max(|δ_i|, |λ|), which moves no eigenvalue by more
than that (dlaed4 shifts the origin to the nearest pole instead, to get the relative
distances that accurate eigenvectors need). A root is accepted when |f| is within its
rounding level (including the shift of λ by its own rounding), when the step or the
bracket falls below the roundoff of λ, or when quadratic convergence predicts that the
next step would. Accuracy is that of a backward-stable dense solver: each eigenvalue to a
few units of roundoff times max|δ| + ‖z‖², the norm of the matrix (the tests hold it to
32 units against LAPACK). Roots squeezed between poles closer than that level return the
lower pole, which is within the gap; weights whose removal moves no eigenvalue by more
than that level are deflated.

Several problems may share their poles (weights of shape (P, H, d): the harmonics of one
design do); then the midpoint evaluation, which needs the same O(d²) sums as an
iteration, is done once for all H of them.

The work is vectorised across problems and roots. While most roots are still moving,
whole problems iterate: the differences δ_i − λ_k of a block of problems come from one
batched matrix product ([1, −λ_k] times [δ_i; 1]), and the sums Σ z_i² t_i, Σ z_i² t_i²
(t_i = 1/(δ_i − λ_k)) from batched matrix-vector products, over (root, pole) blocks
small enough to stay in cache; the update runs on the unsolved roots only. The few slow
roots of several chunks then iterate together, one row each. Each iteration is O(d²) per
problem of size d, against the O(d³) of a dense solver; in numpy this overtakes LAPACK's
``syevd`` from d ≈ 20 (:data:`pipeline.model.bending.SECULAR_MIN_SIZE`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.model.kernels import root_projections

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

_EPS = float(np.finfo(np.float64).eps)
#: Tolerance factor (units of roundoff times the matrix norm) for deflation and gaps.
DEFLATION_FACTOR = 8.0
#: Iteration cap per root (quadratic convergence needs a handful; bisection guards it).
MAX_ITERATIONS = 60
#: Iterate on whole problems while at least this fraction of the roots is unconverged.
WHOLE_PROBLEMS = 0.1
#: A chunk of problems iterated together has at most this many (root, pole) pairs.
CHUNK_ENTRIES = 1 << 20
#: Newton steps refining each start on its model (the far terms linear).
START_NEWTON = 2
#: The (root, pole) sums are formed in blocks of at most this many entries (in cache).
BLOCK_ENTRIES = 1 << 16
#: Newton steps refining each root relative to its nearest pole (eigenvectors).
REFINE_STEPS = 1


def rank_one_eigenvalues(poles: FloatArray, weights: FloatArray) -> FloatArray:
    """All eigenvalues of diag(δ) + z zᵀ for a stack of problems, ascending.

    Parameters
    ----------
    poles : (P, d)
        Diagonal entries δ, any order.
    weights : (P, d) or (P, H, d)
        z_i² ≥ 0 (only the squares matter for the eigenvalues); with (P, H, d), H
        problems share each row of poles.

    Returns
    -------
    array of the shape of ``weights``, ascending along the last axis
    """
    poles = np.asarray(poles, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    single = weights.ndim == 2
    stacked = weights[:, None, :] if single else weights
    if poles.ndim != 2 or stacked.ndim != 3 or stacked.shape[::2] != poles.shape:
        raise ValueError(f"poles must be (P, d) and weights (P, d) or (P, H, d) of the "
                         f"same P and d, got {poles.shape} and {weights.shape}")
    values = _solve(poles, stacked)
    return values[:, 0] if single else values


def _solve(poles: FloatArray, weights: FloatArray) -> FloatArray:
    """(P, d) poles, (P, H, d) weights -> (P, H, d) ascending eigenvalues."""
    _, n_sets, d = weights.shape
    out = np.empty(weights.shape)
    if out.size == 0:
        return out
    total = weights.sum(axis=2)  # ‖z‖², (P, H)
    scale = np.abs(poles).max(axis=1)[:, None] + total  # ≥ ‖diag(δ) + z zᵀ‖
    tol = DEFLATION_FACTOR * _EPS * scale
    # dropping z_i perturbs the matrix by at most 2|z_i|‖z‖ (in norm)
    active = 4.0 * weights * total[:, :, None] > (tol * tol)[:, :, None]
    # rows whose problems deflate alike share the midpoint evaluation; the others are
    # solved one problem per row
    alike = np.all(active == active[:, :1], axis=(1, 2))
    together, apart = np.flatnonzero(alike), np.flatnonzero(~alike)
    if together.size:
        out[together] = _solve_shared(poles[together], weights[together], active[together, 0],
                                      total[together], tol[together])
    if apart.size:
        out[apart] = _solve_shared(
            np.repeat(poles[apart], n_sets, axis=0), weights[apart].reshape(-1, 1, d),
            active[apart].reshape(-1, d), total[apart].reshape(-1, 1),
            tol[apart].reshape(-1, 1)).reshape(-1, n_sets, d)
    return out


def _solve_shared(
    poles: FloatArray, weights: FloatArray, active: npt.NDArray[np.bool_],
    total: FloatArray, tol: FloatArray,
) -> FloatArray:
    """Problems sharing poles and deflation.

    Parameters
    ----------
    poles : (R, d); weights : (R, H, d); active : (R, d) weights kept, the same for all H
    total, tol : (R, H) ‖z‖² and the roundoff level of each problem

    Returns
    -------
    array, shape (R, H, d), ascending along the last axis
    """
    n_rows, n_sets, d = weights.shape
    n_active = active.sum(axis=1)
    # active poles first, ascending; inactive ones carry a sentinel pole above every root
    # (its weight is zero, so it adds nothing to f) and come back as eigenvalues at the end
    biggest = np.abs(poles).max(axis=1)
    sentinel = (3.0 * biggest + 2.0 * total.max(axis=1) + 1.0)[:, None]  # > max|δ| + 2 scale
    order = np.argsort(np.where(active, poles, np.inf), axis=1, kind="stable")
    delta = np.take_along_axis(np.where(active, poles, sentinel), order, axis=1)
    w = np.take_along_axis(np.where(active[:, None, :], weights, 0.0), order[:, None, :],
                           axis=2)

    roots = np.empty((n_rows * n_sets, d))
    pending: list[_Stragglers] = []
    rows_per_chunk = max(1, CHUNK_ENTRIES // (n_sets * d * d))
    work = np.empty((max(1, min(BLOCK_ENTRIES // (d * d), n_rows * n_sets)), d, d))
    for start in range(0, n_rows, rows_per_chunk):
        sl = slice(start, start + rows_per_chunk)
        lam, stragglers = _whole_problems(delta[sl], w[sl], total[sl], tol[sl], n_active[sl],
                                          work)
        roots[start * n_sets:start * n_sets + lam.shape[0]] = lam
        stragglers.problem += start * n_sets
        pending.append(stragglers)
        # pool the slow roots of several chunks: their per-root loop then runs fewer times
        if sum(g.problem.size for g in pending) * d >= CHUNK_ENTRIES:
            _finish(_Stragglers.concat(pending), roots)
            pending = []
    if pending:
        _finish(_Stragglers.concat(pending), roots)
    roots3 = roots.reshape(n_rows, n_sets, d)
    deflated = np.take_along_axis(poles, order, axis=1)[:, None, :]
    values = np.where(np.arange(d) < n_active[:, None, None], roots3, deflated)
    return np.sort(values, axis=2)


@dataclass
class _State:
    """Per-root iteration state, one entry per unsolved root: arrays of shape (S,)."""

    x: FloatArray  # current λ
    lo: FloatArray  # bracket of λ
    hi: FloatArray
    p_lo: FloatArray  # the poles δ_k, δ_{k+1} around the root (or a sentinel above)
    p_hi: FloatArray
    w_lo: FloatArray  # their weights z_k², z_{k+1}²
    w_hi: FloatArray
    lower_free: npt.NDArray[np.bool_]  # δ_k takes the fitted weight (else δ_{k+1} does)
    predict: FloatArray  # 0.05 u|λ| η² of the last model step η (0 after a bisection)
    f_half: FloatArray  # |f|/2 at the last iterate (inf after a bisection)
    level: FloatArray  # roundoff level of λ, 2u(max|λ| in the bracket + floor)
    far_scale: FloatArray  # (8u)² ‖z‖²: √(far_scale · far part of f') bounds their rounding

    def take(self, sel: tuple[IntArray, ...] | IntArray) -> _State:
        return _State(*(getattr(self, f.name)[sel] for f in fields(self)))

    @staticmethod
    def concat(states: list[_State]) -> _State:
        return _State(*(np.concatenate([getattr(s, f.name) for s in states])
                        for f in fields(_State)))


@dataclass
class _Stragglers:
    """Roots left after the whole-problem iterations, with their iteration state."""

    problem: IntArray  # (S,) problem index
    root: IntArray  # (S,) root index k
    poles: FloatArray  # (S, d) the problem's poles
    weights: FloatArray  # (S, d) and weights
    iterations: IntArray  # (S,) iterations done
    state: _State  # fields of shape (S,)

    @staticmethod
    def concat(groups: list[_Stragglers]) -> _Stragglers:
        def cat(name: str) -> npt.NDArray[Any]:
            return np.concatenate([getattr(g, name) for g in groups])

        return _Stragglers(cat("problem"), cat("root"), cat("poles"), cat("weights"),
                           cat("iterations"), _State.concat([g.state for g in groups]))


def _step(
    st: _State, f: FloatArray, slope: FloatArray
) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """One safeguarded fixed-weight update of st in place, from f and f' at st.x.

    Fixed weight (Bunch, Nielsen & Sorensen 1978): the near pole on the root's side of
    the midpoint keeps its exact weight and the other takes what remains of f' (for the
    top root, the pole below takes all of it); with a constant fitted to f, the model's
    root solves c η² − a η + b = 0 (as in dlaed4). Returns the roots that converged and
    their λ.
    """
    x = st.x
    above = f > 0.0  # the iterate is always inside the bracket
    np.copyto(st.hi, x, where=above)
    np.copyto(st.lo, x, where=~above)
    d1 = st.p_lo - x
    d2 = st.p_hi - x
    r1 = st.w_lo / d1  # the near terms of f, and of f' (r / d)
    r2 = st.w_hi / d2
    n1 = r1 / d1
    n2 = r2 / d2
    s1 = np.where(st.lower_free, (slope - n2) * (d1 * d1), st.w_lo)
    s2 = np.where(st.lower_free, st.w_hi, (slope - n1) * (d2 * d2))
    c = f - s1 / d1 - s2 / d2
    a = c * (d1 + d2) + s1 + s2
    b = c * d1 * d2 + s1 * d2 + s2 * d1
    root = np.sqrt(np.abs(a * a - 4.0 * b * c))
    eta = np.where(a <= 0.0, (a - root) / (2.0 * c), 2.0 * b / (a + root))
    eta = np.where(f * eta >= 0.0, -f / slope, eta)  # also replaces NaN
    new = x + eta
    step = np.abs(eta)
    af = np.abs(f)
    level = st.level
    # safeguards: bisect when the step leaves the bracket or |f| stagnates (from one model
    # step to the next)
    bisect = ~((new > st.lo) & (new < st.hi)) | (af > st.f_half)
    # rounding level of f: 8u(1 + Σ|z_i² t_i|), the two nearest terms exactly, the
    # others by Cauchy-Schwarz, Σ|z_i² t_i| ≤ (‖z‖² Σ z_i² t_i²)^½; plus a shift of
    # λ by its rounding u|λ| (f' u|λ|, where f is smooth on that scale: off the poles)
    far = np.maximum(slope - n1 - n2, 0.0)
    dist = np.minimum(np.abs(d1), np.abs(d2))
    noise = 8.0 * _EPS * (1.0 + np.abs(r1) + np.abs(r2)) + np.sqrt(st.far_scale * far) \
        + level * np.where(dist > 8.0 * level, slope, far)
    # at the root: |f| within that level, or a step below the resolution of λ there
    at_root = (af <= noise) | (new == x)
    # converged: a step below roundoff of λ that is also small against the distance
    # to the nearest pole (otherwise it is a crawl away from a pole of tiny weight),
    # or quadratic convergence predicting the next step, C η² with C from the last
    # two steps, below roundoff; or a bracket shrunk to roundoff (the root may lie
    # closer to a pole than the spacing of floating-point numbers there)
    tiny = (step <= np.minimum(level, 1e-3 * dist)) | (step * step * step <= st.predict)
    done = at_root | (tiny & ~bisect) | (st.hi - st.lo <= 2.0 * level)
    st.predict = (0.05 * level) * (step * step)
    st.f_half = 0.5 * af
    st.x = new
    split = np.flatnonzero(bisect)
    if split.size:
        lo, hi = st.lo[split], st.hi[split]
        # a model step that fell beyond a bracket end that is still the pole (a root
        # closer to the pole than the model resolves): halve the distance in log scale
        reach = np.sqrt((hi - lo) * level[split])
        to_lo = (new[split] <= lo) & (lo == st.p_lo[split])
        to_hi = (new[split] >= hi) & (hi == st.p_hi[split])
        st.x[split] = np.where(to_lo, lo + reach, np.where(to_hi, hi - reach, 0.5 * (lo + hi)))
        st.predict[split] = 0.0  # no prediction after a bisection,
        st.f_half[split] = np.inf  # nor need its point halve |f|
    return done, np.where(at_root, x, st.x)


def _pole_rows(delta: FloatArray) -> FloatArray:
    """[δ; 1] of each problem, (Q, 2, d): with [1, −λ_k] on the left, a matrix product
    forms all differences δ_i − λ_k (each a single rounded subtraction, exactly as
    ``δ_i − λ_k``, and much faster than a broadcast subtraction over short rows)."""
    return np.stack([delta, np.ones_like(delta)], axis=1)


def _sums(
    poles: FloatArray, lam: FloatArray, w: FloatArray, work: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """f(λ_k) and f'(λ_k) at every point, for one or several weight vectors, in blocks.

    Parameters
    ----------
    poles : (Q, 2, d)
        [δ; 1] of each problem (:func:`_pole_rows`).
    lam : (Q, d)
        One point λ_k per root.
    w : (Q, d, c)
        c weight vectors per problem.
    work : (≥ 1, d, d)
        Scratch space for the (root, pole) block t_ki = 1/(δ_i − λ_k).

    Returns
    -------
    f, f' : (Q, d, c) each
    """
    n, d = lam.shape
    f = np.empty((n, d, w.shape[2]))
    df = np.empty_like(f)
    left = np.stack([np.ones_like(lam), -lam], axis=2)  # [1, −λ_k], (Q, d, 2)
    for s in range(0, n, work.shape[0]):
        e = min(n, s + work.shape[0])
        t = work[:e - s]
        np.matmul(left[s:e], poles[s:e], out=t)  # δ_i − λ_k, (problem, root, pole)
        np.reciprocal(t, out=t)
        np.matmul(t, w[s:e], out=f[s:e])
        np.multiply(t, t, out=t)
        np.matmul(t, w[s:e], out=df[s:e])
    f += 1.0
    return f, df


def _whole_problems(
    delta: FloatArray, w: FloatArray, total: FloatArray, tol: FloatArray,
    n_active: IntArray, work: FloatArray,
) -> tuple[FloatArray, _Stragglers]:
    """Root k of every problem, k < n_active, by safeguarded fixed-weight iteration.

    Iterations run on whole problems while most roots are still moving; the others are
    returned for :func:`_finish`.

    Parameters
    ----------
    delta : (R, d)
        Sorted active poles (sentinels after them), shared by the H problems of a row.
    w : (R, H, d)
        Their weights (zero after them).
    total, tol : (R, H)
        ‖z‖² and the roundoff level of each problem.
    n_active : (R,)
        Number of active poles.
    work : (≥ 1, d, d)
        Scratch space.

    Returns
    -------
    roots : (R·H, d)
        Converged roots, problem (r, h) in row r·H + h; entries k ≥ n_active and those
        of the stragglers are meaningless.
    stragglers
        The unconverged roots (problem indices local to this call).
    """
    n_rows, n_sets, d = w.shape
    q = n_rows * n_sets
    k = np.arange(d)
    top = np.take_along_axis(delta, np.maximum(n_active - 1, 0)[:, None], axis=1)  # δ_last
    nxt = np.concatenate([delta[:, 1:], delta[:, -1:]], axis=1)

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # f at the midpoints of the pole intervals, once for the H problems of a row
        mid_row = 0.5 * (delta + nxt)
        f_row, df_row = _sums(_pole_rows(delta), mid_row,
                              np.ascontiguousarray(np.swapaxes(w, 1, 2)), work)
        # the top root's interval (δ_last, δ_last + ‖z‖²] depends on the problem
        mid_top = top + 0.5 * total  # (R, H)
        t_top = 1.0 / (delta[:, None, :] - mid_top[:, :, None])
        wt_top = w * t_top
        f_top = 1.0 + wt_top.sum(axis=2)
        df_top = (wt_top * t_top).sum(axis=2)

        # one row per problem from here on
        rep = np.repeat(np.arange(n_rows), n_sets)
        delta_q, w_q, total_q, tol_q = delta[rep], w.reshape(q, d), total.reshape(q, 1), \
            tol.reshape(q, 1)
        last = k[None, :] == n_active[rep, None] - 1  # (Q, d): no pole above
        upper = np.where(last, top[rep] + 2.0 * total_q + 1.0, nxt[rep])  # or a sentinel
        w_next = np.concatenate([w_q[:, 1:], np.zeros((q, 1))], axis=1)
        mid = np.where(last, mid_top.reshape(q, 1), mid_row[rep])
        f_mid = np.where(last, f_top.reshape(q, 1), np.swapaxes(f_row, 1, 2).reshape(q, d))
        df_mid = np.where(last, df_top.reshape(q, 1), np.swapaxes(df_row, 1, 2).reshape(q, d))
        width = np.minimum(upper - delta_q, total_q)  # λ_k − δ_k ∈ (0, width]
        todo = (k[None, :] < n_active[rep, None]) & (width > tol_q)  # else squeezed
        roof = delta_q + width
        below = (f_mid >= 0.0) | (mid >= roof)  # the root is at or below the midpoint
        lo_b = np.where(below, delta_q, mid)
        hi_b = np.where(below, np.minimum(mid, roof), roof)
        # start: the two nearest poles exactly, the others frozen at the midpoint; the
        # model is solved relative to the pole on the root's side
        near_lo = below | last
        origin = np.where(near_lo, delta_q, upper)
        d_lo = delta_q - origin
        d_hi = upper - origin
        c = f_mid - w_q / (delta_q - mid) - w_next / (upper - mid)
        a = c * (d_lo + d_hi) + w_q + w_next
        b = c * d_lo * d_hi + w_q * d_hi + w_next * d_lo
        x = origin + 2.0 * b / (a + np.sqrt(np.abs(a * a - 4.0 * b * c)))
        x = np.where(np.isfinite(x) & (x > lo_b) & (x < hi_b), x, 0.5 * (lo_b + hi_b))
        # refined: the other terms as a line through their value and slope at the
        # midpoint, by Newton steps on the model from that start
        slope_far = df_mid - w_q / (delta_q - mid) ** 2 - w_next / (upper - mid) ** 2

        for _ in range(START_NEWTON):
            e1 = delta_q - x
            e2 = upper - x
            r1 = w_q / e1
            r2 = w_next / e2
            step = (c + slope_far * (x - mid) + r1 + r2) / (slope_far + r1 / e1 + r2 / e2)
            x_new = x - step
            x = np.where(np.isfinite(x_new) & (x_new > lo_b) & (x_new < hi_b), x_new, x)
        # the iteration state holds the unsolved roots only, flattened (problem, root)
        todo_at = np.flatnonzero(todo)
        full = todo_at.size == q * d

        def pick(a: npt.NDArray[Any]) -> npt.NDArray[Any]:
            flat = np.broadcast_to(a, (q, d)).reshape(-1)
            return flat.copy() if full else flat[todo_at]  # the state owns its arrays

        st = _State(x=pick(x), lo=pick(lo_b), hi=pick(hi_b), p_lo=pick(delta_q),
                    p_hi=pick(upper), w_lo=pick(w_q), w_hi=pick(w_next),
                    lower_free=pick(~(near_lo & ~last)), predict=np.zeros(todo_at.size),
                    f_half=np.full(todo_at.size, np.inf),
                    level=pick(2.0 * _EPS * (np.maximum(np.abs(lo_b), np.abs(hi_b)) + tol_q)),
                    far_scale=pick((8.0 * _EPS) ** 2 * total_q))

        lam = delta_q.copy()
        points = x  # every root's current point, (Q, d)
        wv = w_q[:, :, None]
        pole_rows = _pole_rows(delta_q)
        alive = np.ones(todo_at.size, dtype=bool)
        iteration = 0
        while (iteration < MAX_ITERATIONS and alive.any()
               and alive.sum() >= WHOLE_PROBLEMS * q * d):
            iteration += 1
            f, df = _sums(pole_rows, points, wv, work)
            at = slice(None) if todo_at.size == q * d else todo_at  # (a view when all)
            done, value = _step(st, f.reshape(-1)[at], df.reshape(-1)[at])
            solved = alive & done
            lam.reshape(-1)[todo_at[solved]] = value[solved]
            alive &= ~done
            if alive.sum() < 0.8 * alive.size:  # drop the solved roots from the state
                keep = np.flatnonzero(alive)
                todo_at, st, alive = todo_at[keep], st.take(keep), alive[keep]
            points.reshape(-1)[todo_at] = st.x

        keep = np.flatnonzero(alive)
        rp, rk = np.divmod(todo_at[keep], d)
    return lam, _Stragglers(rp, rk, delta_q[rp], w_q[rp], np.full(rp.shape[0], iteration),
                            st.take(keep))


def _finish(rows: _Stragglers, roots: FloatArray) -> None:
    """Iterate the stragglers one row (root) each; their roots go into ``roots`` (Q, d).

    The sums run over cache-sized blocks of roots laid out pole-major (so the differences
    and sums run along contiguous rows); converged roots are dropped once they are a third.
    """
    rs, iterations = rows.state, rows.iterations
    poles, w = rows.poles, rows.weights  # (S, d)
    d = poles.shape[1]
    out = np.empty(rows.problem.shape[0])
    index = np.arange(rows.problem.shape[0])  # of each row
    alive = np.ones(index.shape[0], dtype=bool)
    width = max(1, BLOCK_ENTRIES // max(d, 1))
    t_block, u_block = np.empty((d, width)), np.empty((d, width))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        while index.size:
            n = index.size
            f, slope = np.empty(n), np.empty(n)
            for s in range(0, n, width):
                e = min(n, s + width)
                t, u = t_block[:, :e - s], u_block[:, :e - s]
                np.subtract(poles[s:e].T, rs.x[s:e], out=t)  # δ_i − λ, (pole, root)
                np.reciprocal(t, out=t)
                np.multiply(t, w[s:e].T, out=u)
                np.sum(u, axis=0, out=f[s:e])
                np.multiply(u, t, out=u)
                np.sum(u, axis=0, out=slope[s:e])
            done, value = _step(rs, f + 1.0, slope)
            iterations = iterations + 1
            # the cap is not reached in practice: bisection has shrunk the bracket
            capped = ~done & (iterations >= MAX_ITERATIONS)
            value = np.where(done, value, rs.x)
            new = alive & (done | capped)
            out[index[new]] = value[new]
            alive &= ~new
            if alive.sum() < 0.67 * alive.size:
                keep = np.flatnonzero(alive)
                index, rs, iterations = index[keep], rs.take(keep), iterations[keep]
                poles, w, alive = poles[keep], w[keep], alive[keep]
    roots[rows.problem, rows.root] = out


def rank_one_root_projections(
    poles: FloatArray, weights: FloatArray, values: FloatArray, project: FloatArray,
    root: IntArray,
) -> FloatArray:
    """Projection of one eigenvector of diag(δ) + z zᵀ per problem, from its eigenvalues.

    The eigenvector of root λ_k is v ∝ (diag(δ) − λ_k)⁻¹ z, its differences δ_i − λ_k
    computed relative to the nearest pole (one safeguarded Newton step on
    η(g − η) f(δ_o + η), relative accuracy also next to a pole); poles closer than the
    roundoff level are rotated together first (as LAPACK's dlaed2), and a root on a pole
    (a zero weight) has the unit vector of that pole. Only the signs of z come from the
    problem (fold them into ``project``). The residual ‖(A − λ_k)v‖ = |f(λ_k)| ‖z‖ / ‖y‖
    (f the secular function, y the unnormalised vector) is O(u‖A‖) since
    Σ z_i² / |δ_i − λ_k| ≤ ‖z‖ ‖y‖; the direction is accurate to u‖A‖ over the gap to the
    neighbouring roots, as for any eigenvector. Unlike the eigenvectors of all roots at
    once (Gu & Eisenstat 1994: weights recomputed from every root) this costs O(d) per
    root, with no O(d²) step. Compiled, one root at a time
    (:func:`pipeline.model.kernels.root_projection`).

    Parameters
    ----------
    poles : (u, d) δ, any order; weights : (u, d) z_i² ≥ 0
    values : (u, d) all eigenvalues of each problem, ascending
        (:func:`rank_one_eigenvalues`)
    project : (u, d, c) row i: what a unit amplitude of coordinate i contributes (sign of
        z_i included)
    root : (u,) which eigenvalue of each problem, 0-based; or (u, R): R roots of each

    Returns
    -------
    array (u, c) (or (u, R, c)): Σ_i project_i v_i of the unit eigenvector v of root
    ``root[j]``
    """
    root = np.asarray(root, dtype=np.intp)
    single = root.ndim == 1
    out = root_projections(poles, weights, values, project, root[:, None] if single else root)
    return out[:, 0] if single else out

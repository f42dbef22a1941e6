"""Eigenvalues of diagonal-plus-rank-one matrices, batched: diag(δ) + z zᵀ.

The eigenvalues λ of diag(δ) + z zᵀ are the poles δ_i whose weight z_i² vanishes
(deflated) and the roots of the secular equation

    f(λ) = 1 + Σ_i z_i² / (δ_i − λ) = 0,

one root in each interval (δ_k, δ_{k+1}) between consecutive active poles and the last in
(δ_last, δ_last + ‖z‖²] (Golub 1973). f increases between poles, so every root is
bracketed. As in LAPACK's dlaed4, f at the interval's midpoint picks the half holding the
root and puts the origin at that half's pole (the differences δ_i − origin are formed
once, so the distance to the nearest pole stays accurate), and a two-pole model with the
other terms frozen at the midpoint gives the start. The iteration is the fixed-weight
rational method of Bunch, Nielsen & Sorensen (1978), quadratically convergent, with
bisection when a step leaves the bracket or |f| stops falling.

Accuracy is that of a backward-stable dense solver: each eigenvalue to a few units of
roundoff times max|δ| + ‖z‖², the norm of the matrix (the tests hold it to 32 units
against LAPACK). Roots squeezed between poles closer than that level return the lower
pole, which is within the gap; weights whose removal moves no eigenvalue by more than that
level are deflated.

The work is vectorised across problems and roots. While most roots are still moving,
whole problems iterate with the sums Σ z_i² t_i, Σ z_i² t_i² (t_i = 1/(δ_i − λ_k)) as
batched matrix-vector products over (root, pole) arrays; the few slow roots then iterate
alone. Each iteration is O(d²) per problem of size d, against the O(d³) of a dense solver;
in numpy this overtakes LAPACK's ``syevd`` from d ≈ 20 (:data:`pipeline.eigensolver.
SECULAR_MIN_SIZE`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_EPS = float(np.finfo(np.float64).eps)
#: Tolerance factor (units of roundoff times the matrix norm) for deflation and gaps.
DEFLATION_FACTOR = 8.0
#: Iteration cap per root (quadratic convergence needs a handful; bisection guards it).
MAX_ITERATIONS = 60
#: Iterate on whole problems while at least this fraction of the roots is unconverged.
WHOLE_PROBLEMS = 0.5
#: Work arrays hold at most this many (root, pole) entries at once.
CHUNK_ENTRIES = 1 << 19


def rank_one_eigenvalues(poles: FloatArray, weights: FloatArray) -> FloatArray:
    """All eigenvalues of diag(δ) + z zᵀ for a stack of problems, ascending.

    Parameters
    ----------
    poles : (P, d)
        Diagonal entries δ, any order.
    weights : (P, d)
        z_i² ≥ 0 (only the squares matter for the eigenvalues).

    Returns
    -------
    array, shape (P, d), ascending per row
    """
    poles = np.asarray(poles, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if poles.shape != weights.shape or poles.ndim != 2:
        raise ValueError(f"poles and weights must be (P, d) arrays of one shape, got "
                         f"{poles.shape} and {weights.shape}")
    n_problems, d = poles.shape
    if n_problems == 0 or d == 0:
        return np.empty((n_problems, d))
    total = weights.sum(axis=1)  # ‖z‖²
    scale = np.abs(poles).max(axis=1) + total  # ≥ ‖diag(δ) + z zᵀ‖
    tol = DEFLATION_FACTOR * _EPS * scale
    # dropping z_i perturbs the matrix by at most 2|z_i|‖z‖ (in norm)
    active = 4.0 * weights * total[:, None] > (tol * tol)[:, None]
    n_active = active.sum(axis=1)
    # active poles first, ascending; inactive ones carry a sentinel pole above every root
    # (its weight is zero, so it adds nothing to f) and come back as eigenvalues at the end
    sentinel = (np.abs(poles).max(axis=1) + 2.0 * scale + 1.0)[:, None]
    order = np.argsort(np.where(active, poles, np.inf), axis=1, kind="stable")
    delta = np.take_along_axis(np.where(active, poles, sentinel), order, axis=1)
    w = np.take_along_axis(np.where(active, weights, 0.0), order, axis=1)

    roots = delta.copy()
    pending: list[_Stragglers] = []
    step = max(1, CHUNK_ENTRIES // (d * d))
    # (problem, root, pole) work arrays, allocated once for all chunks
    work = np.empty((2, min(step, n_problems), d, d))
    for start in range(0, n_problems, step):
        sl = slice(start, start + step)
        roots[sl], stragglers = _whole_problems(delta[sl], w[sl], total[sl], tol[sl],
                                                n_active[sl], work)
        stragglers.problem += start
        pending.append(stragglers)
        # pool the slow roots of several chunks: their per-root loop then runs fewer times
        if sum(g.problem.size for g in pending) * d >= CHUNK_ENTRIES:
            _finish(_Stragglers.concat(pending), w, roots)
            pending = []
    if pending:
        _finish(_Stragglers.concat(pending), w, roots)
    values = np.where(np.arange(d)[None, :] < n_active[:, None], roots,
                      np.take_along_axis(poles, order, axis=1))
    return np.sort(values, axis=1)


@dataclass
class _State:
    """Per-root iteration state; arrays of one shape ((P, d) or (R,)), τ = λ − origin."""

    x: FloatArray  # current τ
    lo: FloatArray  # bracket of τ
    hi: FloatArray
    d_lo: FloatArray  # δ_k − origin (0 or −gap)
    d_hi: FloatArray  # δ_{k+1} − origin (gap or 0)
    origin: FloatArray
    prev: FloatArray  # last model step (0 after a bisection: no prediction)
    f_prev: FloatArray  # |f| at the last iterate
    fixed_lo: FloatArray  # z_k² where the origin is δ_k (a pole above exists), else 0
    fixed_hi: FloatArray  # z_{k+1}² where the origin is δ_{k+1}, else 0
    free_lo: FloatArray  # 1 where the pole δ_k takes the fitted weight, else 0
    free_hi: FloatArray  # 1 where the pole δ_{k+1} takes the fitted weight, else 0
    w_lo: FloatArray  # z_k², z_{k+1}²
    w_hi: FloatArray
    total: FloatArray  # ‖z‖²
    floor: FloatArray  # absolute floor of the convergence level

    def take(self, sel: tuple[npt.NDArray[np.intp], ...] | npt.NDArray[np.intp]) -> _State:
        return _State(*(getattr(self, f.name)[sel] for f in fields(self)))

    @staticmethod
    def concat(states: list[_State]) -> _State:
        return _State(*(np.concatenate([getattr(s, f.name) for s in states])
                        for f in fields(_State)))


@dataclass
class _Stragglers:
    """Roots left after the whole-problem iterations, with their iteration state."""

    problem: npt.NDArray[np.intp]  # (R,) problem index
    root: npt.NDArray[np.intp]  # (R,) root index k
    diff: FloatArray  # (R, d) δ_i − origin
    iterations: npt.NDArray[np.intp]  # (R,) iterations done
    state: _State  # fields of shape (R,)

    @staticmethod
    def concat(groups: list[_Stragglers]) -> _Stragglers:
        return _Stragglers(np.concatenate([g.problem for g in groups]),
                           np.concatenate([g.root for g in groups]),
                           np.concatenate([g.diff for g in groups]),
                           np.concatenate([g.iterations for g in groups]),
                           _State.concat([g.state for g in groups]))


def _step(
    st: _State, f: FloatArray, slope: FloatArray
) -> tuple[npt.NDArray[np.bool_], FloatArray]:
    """One safeguarded fixed-weight update of st in place, from f and f' at st.x.

    Fixed weight (Bunch, Nielsen & Sorensen 1978): the pole at the origin keeps its exact
    weight and the other near pole takes what remains of f' (for the top root, the pole
    below takes all of it); with a constant fitted to f, the model's root solves
    c η² − a η + b = 0 (as in dlaed4). Returns the roots that converged and their λ.
    """
    x = st.x
    st.hi = np.where(f > 0.0, np.minimum(st.hi, x), st.hi)
    st.lo = np.where(f < 0.0, np.maximum(st.lo, x), st.lo)
    d1 = st.d_lo - x
    d2 = st.d_hi - x
    d11 = d1 * d1
    d22 = d2 * d2
    near_lo = st.w_lo / d11
    near_hi = st.w_hi / d22
    rest = slope - np.where(st.fixed_lo > 0.0, near_lo, 0.0) - np.where(st.fixed_hi > 0.0,
                                                                        near_hi, 0.0)
    s1 = st.fixed_lo + rest * d11 * st.free_lo
    s2 = st.fixed_hi + rest * d22 * st.free_hi
    c = f - s1 / d1 - s2 / d2
    a = c * (d1 + d2) + s1 + s2
    b = c * d1 * d2 + s1 * d2 + s2 * d1
    root = np.sqrt(np.abs(a * a - 4.0 * b * c))
    eta = np.where(a <= 0.0, (a - root) / (2.0 * c), 2.0 * b / (a + root))
    eta = np.where(f * eta >= 0.0, -f / slope, eta)  # also replaces NaN
    new = x + eta
    step = np.abs(eta)
    level = 2.0 * _EPS * (np.abs(st.origin + new) + st.floor)
    # converged: a step below roundoff of λ that is also small against τ (otherwise it
    # is a crawl away from a pole of tiny weight), or quadratic convergence predicting
    # the next step, C η² with C from the last two steps, below roundoff
    # rounding level of f: 8u(1 + Σ|z_i² t_i|); the two nearest terms exactly, the
    # others by Cauchy-Schwarz, Σ|z_i² t_i| ≤ (‖z‖² Σ z_i² t_i²)^½
    far = np.maximum(slope - near_lo - near_hi, 0.0)
    noise = 8.0 * _EPS * (1.0 + near_lo * np.abs(d1) + near_hi * np.abs(d2)
                          + np.sqrt(st.total * far))
    at_root = np.abs(f) <= noise
    tiny = ((step <= level) & (step <= 1e-3 * np.abs(x))) \
        | (step * step * step <= 0.05 * level * st.prev * st.prev) \
        | (st.hi - st.lo <= level) | (f == 0.0)
    # safeguards: bisect when the step leaves the bracket or |f| stagnates
    bisect = ~((new > st.lo) & (new < st.hi)) | (np.abs(f) > 0.5 * st.f_prev)
    done = at_root | (tiny & ~bisect)
    st.prev = np.where(bisect, 0.0, step)
    st.f_prev = np.abs(f)
    st.x = np.where(bisect, 0.5 * (st.lo + st.hi), new)
    return done, st.origin + np.where(at_root, x, new)


def _whole_problems(
    delta: FloatArray, w: FloatArray, total: FloatArray, tol: FloatArray,
    n_active: npt.NDArray[np.intp], work: FloatArray,
) -> tuple[FloatArray, _Stragglers]:
    """Root k of every problem, k < n_active, by safeguarded fixed-weight iteration.

    Iterations run on whole problems (sums as matrix-vector products) while most roots
    are still moving; the others are returned for :func:`_finish`.

    Parameters
    ----------
    delta, w : (P, d)
        Sorted active poles (sentinels after them) and their weights (zero after them).
    total, tol : (P,)
        ‖z‖² and the roundoff level of each problem.
    n_active : (P,)
        Number of active poles.
    work : (2, ≥ P, d, d)
        Scratch space.

    Returns
    -------
    roots : (P, d)
        Converged roots; entries k ≥ n_active and those of the stragglers are meaningless.
    stragglers
        The unconverged roots (problem indices local to this call).
    """
    p, d = delta.shape
    k = np.arange(d)
    top = (delta[:, -1] + 2.0 * total + 1.0)[:, None]
    upper = np.concatenate([delta[:, 1:], top], axis=1)  # next pole (or a sentinel)
    w_next = np.concatenate([w[:, 1:], np.zeros((p, 1))], axis=1)
    width = np.minimum(upper - delta, total[:, None])  # λ_k − δ_k ∈ (0, width]
    real = k[None, :] < n_active[:, None]
    last = k[None, :] == n_active[:, None] - 1  # no pole above: origin at δ_k
    todo = real & (width > tol[:, None])  # else squeezed between roundoff-close poles
    lam = delta.copy()
    wv = w[:, :, None]

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # f at the midpoint picks the half and puts the origin at that half's pole (as
        # dlaed4: the differences δ_i − origin are then accurate near the root)
        mid = delta + 0.5 * width
        t = np.subtract(delta[:, None, :], mid[:, :, None], out=work[0, :p])  # (P, root, pole)
        np.reciprocal(t, out=t)
        f_mid = 1.0 + (t @ wv)[..., 0]
        left = (f_mid >= 0.0) | last | ~todo
        origin = np.where(left, delta, upper)
        diff = np.subtract(delta[:, None, :], origin[:, :, None], out=work[1, :p])
        d_lo = delta - origin
        d_hi = upper - origin
        half = 0.5 * width
        lo_b = np.where(left, 0.0, d_lo + half)
        hi_b = np.where(left, np.where(f_mid >= 0.0, half, width), 0.0)
        # start: the two nearest poles exactly, the others frozen at the midpoint
        c = f_mid - w / (delta - mid) - w_next / (upper - mid)
        a = c * (d_lo + d_hi) + w + w_next
        b = c * d_lo * d_hi + w * d_hi + w_next * d_lo
        x = 2.0 * b / (a + np.sqrt(np.abs(a * a - 4.0 * b * c)))
        x = np.where(~np.isfinite(x) | (x <= lo_b) | (x >= hi_b), 0.5 * (lo_b + hi_b), x)
        x = np.where(todo, x, -1.0)  # rows not solved: any finite point off the poles
        fixed = left & ~last  # origin δ_k with a pole above; ~left: origin δ_{k+1}
        st = _State(x=x, lo=lo_b, hi=hi_b, d_lo=d_lo, d_hi=d_hi, origin=origin,
                    prev=np.zeros((p, d)), f_prev=np.full((p, d), np.inf),
                    fixed_lo=np.where(fixed, w, 0.0), fixed_hi=np.where(left, 0.0, w_next),
                    free_lo=(~fixed).astype(np.float64), free_hi=fixed.astype(np.float64),
                    w_lo=w, w_hi=w_next, total=np.broadcast_to(total[:, None], (p, d)),
                    floor=np.broadcast_to(tol[:, None], (p, d)))

        iteration = 0
        while iteration < MAX_ITERATIONS and todo.mean() >= WHOLE_PROBLEMS:
            iteration += 1
            np.subtract(diff, st.x[:, :, None], out=t)
            np.reciprocal(t, out=t)
            f = 1.0 + (t @ wv)[..., 0]
            np.multiply(t, t, out=t)
            done, value = _step(st, f, (t @ wv)[..., 0])
            lam = np.where(todo & done, value, lam)
            todo &= ~done

        rp, rk = np.nonzero(todo)
    return lam, _Stragglers(rp, rk, diff[rp, rk], np.full(rp.shape[0], iteration),
                            st.take((rp, rk)))


def _finish(rows: _Stragglers, w: FloatArray, roots: FloatArray) -> None:
    """Iterate the stragglers one row (root) each; their roots go into ``roots`` (P, d)."""
    rs, rdiff, rw, iterations = rows.state, rows.diff, w[rows.problem], rows.iterations
    out = np.empty(rows.problem.shape[0])
    live = np.arange(rows.problem.shape[0])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        while live.size:
            rt = 1.0 / (rdiff - rs.x[:, None])
            wt = rt * rw
            f = 1.0 + wt.sum(axis=1)
            wt *= rt
            done, value = _step(rs, f, wt.sum(axis=1))
            out[live[done]] = value[done]
            iterations = iterations + 1
            # the cap is not reached in practice: bisection has shrunk the bracket
            capped = ~done & (iterations >= MAX_ITERATIONS)
            out[live[capped]] = rs.origin[capped] + rs.x[capped]
            keep = np.flatnonzero(~(done | capped))
            live, rs, iterations = live[keep], rs.take(keep), iterations[keep]
            rdiff, rw = rdiff[keep], rw[keep]
    roots[rows.problem, rows.root] = out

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
design do); each is still solved on its own, so a design's eigenvalues do not depend on
the batch it is solved in (on one kind of CPU: the sums of f and f' may be reassociated
for its vector width). NaN or inf in a problem gives NaN eigenvalues.

The iteration is compiled (numba): one problem at a time, one root at a time, each
iteration one pass over the d poles for f and f' (2.5 iterations per root on average for
the packet problems) and O(1) scalar work. That is O(d²) per problem of size d, against
the O(d³) of a dense solver, and faster than LAPACK's ``syevd`` from d = 3 up (d = 30:
8 µs against 31 µs per problem; d = 54: 17 µs against 98 µs).
"""

from __future__ import annotations

import numba
import numpy as np

from pipeline._arrays import FloatArray
from pipeline.model.kernels import DEFLATION_FACTOR, stable_argsort

_EPS = float(np.finfo(np.float64).eps)
#: Iteration cap per root (quadratic convergence needs a handful; bisection guards it).
MAX_ITERATIONS = 60
#: Newton steps refining each start on its model (the far terms linear).
START_NEWTON = 2


def rank_one_eigenvalues(poles: FloatArray, weights: FloatArray, count: int | None = None
                         ) -> FloatArray:
    """The eigenvalues of diag(δ) + z zᵀ for a stack of problems, ascending: all of them, or
    the lowest ``count``.

    The roots increase with their interval (root k lies in [δ_k, δ_{k+1}] of the active
    poles), so the lowest ``count`` eigenvalues are among the deflated poles and roots
    0..count−1: only those roots are computed, each as it would be among all of them, so
    the values are bit for bit the first ``count`` of the full solve.

    Parameters
    ----------
    poles : (P, d)
        Diagonal entries δ, any order.
    weights : (P, d) or (P, H, d)
        z_i² ≥ 0 (only the squares matter for the eigenvalues); with (P, H, d), H
        problems share each row of poles.
    count : eigenvalues wanted per problem (default all d; more than d means d)

    Returns
    -------
    array of the shape of ``weights`` (last axis min(count, d)), ascending along it
    """
    poles = np.asarray(poles, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    single = weights.ndim == 2
    stacked = weights[:, None, :] if single else weights
    if poles.ndim != 2 or stacked.ndim != 3 or stacked.shape[::2] != poles.shape:
        raise ValueError(f"poles must be (P, d) and weights (P, d) or (P, H, d) of the "
                         f"same P and d, got {poles.shape} and {weights.shape}")
    d = poles.shape[1]
    wanted = d if count is None else min(int(count), d)
    if wanted < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    values = _solve(poles, stacked, wanted)
    return values[:, 0] if single else values


def _solve(poles: FloatArray, weights: FloatArray, count: int) -> FloatArray:
    """(P, d) poles, (P, H, d) weights -> (P, H, count) lowest eigenvalues, ascending."""
    out = np.empty((*weights.shape[:2], count))
    if out.size:
        _solve_all(np.ascontiguousarray(poles), np.ascontiguousarray(weights), out)
    return out


# The kernels below run one problem at a time, one root at a time, compiled by numba
# (``error_model="numpy"``: a division by zero gives ±inf or NaN, as in numpy, instead of
# raising). Only the sums of f and f' may be reassociated (so that they vectorise); the
# iteration itself keeps IEEE semantics, which its tests such as ``x + η == x`` need.


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _secular_sums(delta: FloatArray, w: FloatArray, n: int, x: float) -> tuple[float, float]:
    """f(x) = 1 + Σ_i w_i / (δ_i − x) and f'(x) = Σ_i w_i / (δ_i − x)² over i < n."""
    f = 0.0
    df = 0.0
    for i in range(n):
        t = 1.0 / (delta[i] - x)
        wt = w[i] * t
        f += wt
        df += wt * t
    return 1.0 + f, df


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_all(poles: FloatArray, weights: FloatArray, out: FloatArray) -> None:
    """The lowest c eigenvalues of every problem (p, h): poles (P, d), weights (P, H, d) ->
    out (P, H, c), c ≤ d."""
    n_rows, n_sets, d = weights.shape
    count = out.shape[2]
    delta = np.empty(d)
    w = np.empty(d)
    values = np.empty(d)
    order = np.empty(d, dtype=np.intp)
    for p in range(n_rows):
        stable_argsort(poles[p], order)
        biggest = 0.0
        for i in range(d):
            biggest = max(biggest, abs(poles[p, i]))
        for s in range(n_sets):
            total = 0.0
            for i in range(d):
                total += weights[p, s, i]
            tol = DEFLATION_FACTOR * _EPS * (biggest + total)
            if not np.isfinite(tol):  # NaN or inf in the problem: no eigenvalues
                out[p, s] = np.nan
                continue
            for i in range(d):
                values[i] = np.inf  # the roots not computed sort last
            root_total = np.sqrt(total)
            # active poles ascending in delta[:n]; a deflated pole is an eigenvalue
            # (dropping z_i perturbs the matrix by at most 2|z_i|‖z‖ in norm; in square
            # roots, which neither overflow nor underflow at extreme scales)
            n = 0
            free = d
            for j in range(d):
                i = order[j]
                if 2.0 * np.sqrt(weights[p, s, i]) * root_total > tol:
                    delta[n] = poles[p, i]
                    w[n] = weights[p, s, i]
                    n += 1
                else:
                    free -= 1
                    values[free] = poles[p, i]
            # roots above the count-th are above count values already: never among them
            for k in range(min(n, count)):
                values[k] = _root(delta, w, n, k, total, tol)
            _sort(values)
            out[p, s] = values[:count]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sort(x: FloatArray) -> None:
    """Sort x ascending in place (insertion sort; the roots come nearly sorted)."""
    for i in range(1, x.shape[0]):
        v = x[i]
        j = i
        while j > 0 and x[j - 1] > v:
            x[j] = x[j - 1]
            j -= 1
        x[j] = v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _root(delta: FloatArray, w: FloatArray, n: int, k: int, total: float, tol: float
          ) -> float:
    """Root k of f in (δ_k, δ_{k+1}) (the last in (δ_last, δ_last + ‖z‖²]).

    The start: f at the interval's midpoint picks the half holding the root; a model with
    the two nearest poles exact and the other terms frozen at the midpoint gives a first
    point, refined by Newton steps on the model with the other terms as a line through
    their value and slope at the midpoint. Then :func:`_iterate`.
    """
    lower = delta[k]
    last = k == n - 1
    if last:
        upper = delta[n - 1] + 2.0 * total + 1.0  # a sentinel pole of weight zero
        w_next = 0.0
        mid = delta[n - 1] + 0.5 * total
    else:
        upper = delta[k + 1]
        w_next = w[k + 1]
        mid = 0.5 * (lower + upper)
    width = min(upper - lower, total)  # λ_k − δ_k ∈ (0, width]
    if not width > tol:
        return lower  # squeezed between poles closer than the roundoff level
    f_mid, df_mid = _secular_sums(delta, w, n, mid)
    roof = lower + width
    below = f_mid >= 0.0 or mid >= roof  # the root is at or below the midpoint
    lo = lower if below else mid
    hi = min(mid, roof) if below else roof
    # the model is solved relative to the pole on the root's side
    near_lo = below or last
    origin = lower if near_lo else upper
    d_lo = lower - origin
    d_hi = upper - origin
    c = f_mid - w[k] / (lower - mid) - w_next / (upper - mid)
    a = c * (d_lo + d_hi) + w[k] + w_next
    b = c * d_lo * d_hi + w[k] * d_hi + w_next * d_lo
    x = origin + 2.0 * b / (a + np.sqrt(abs(a * a - 4.0 * b * c)))
    if not (np.isfinite(x) and lo < x < hi):
        x = 0.5 * (lo + hi)
    slope_far = df_mid - w[k] / (lower - mid) ** 2 - w_next / (upper - mid) ** 2
    for _ in range(START_NEWTON):
        e1 = lower - x
        e2 = upper - x
        r1 = w[k] / e1
        r2 = w_next / e2
        x_new = x - (c + slope_far * (x - mid) + r1 + r2) / (slope_far + r1 / e1 + r2 / e2)
        if np.isfinite(x_new) and lo < x_new < hi:
            x = x_new
    level = 2.0 * _EPS * (max(abs(lo), abs(hi)) + tol)  # roundoff level of λ
    far_scale = (8.0 * _EPS) ** 2 * total
    return _iterate(delta, w, n, x, lo, hi, lower, upper, w[k], w_next,
                    not near_lo or last, level, far_scale)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _iterate(delta: FloatArray, w: FloatArray, n: int, x: float, lo: float, hi: float,
             p_lo: float, p_hi: float, w_lo: float, w_hi: float, lower_free: bool,
             level: float, far_scale: float) -> float:
    """Safeguarded fixed-weight iteration from x in the bracket (lo, hi).

    Fixed weight (Bunch, Nielsen & Sorensen 1978): the near pole on the root's side of
    the midpoint keeps its exact weight and the other (p_lo, p_hi: the poles around the
    root) takes what remains of f' (for the top root, the pole below takes all of it);
    with a constant fitted to f, the model's root solves c η² − a η + b = 0 (as in
    dlaed4). Bisection when the step leaves the bracket or |f| does not halve from one
    model step to the next.
    """
    predict = 0.0  # 0.05 u|λ| η² of the last model step η (0 after a bisection)
    f_half = np.inf  # |f|/2 at the last iterate (inf after a bisection)
    for _ in range(MAX_ITERATIONS):
        f, slope = _secular_sums(delta, w, n, x)
        if f > 0.0:  # the iterate is always inside the bracket
            hi = x
        else:
            lo = x
        d1 = p_lo - x
        d2 = p_hi - x
        i1 = 1.0 / d1
        i2 = 1.0 / d2
        r1 = w_lo * i1  # the near terms of f, and of f' (r / d)
        r2 = w_hi * i2
        n1 = r1 * i1
        n2 = r2 * i2
        if lower_free:
            s1 = (slope - n2) * (d1 * d1)
            s2 = w_hi
        else:
            s1 = w_lo
            s2 = (slope - n1) * (d2 * d2)
        c = f - s1 * i1 - s2 * i2
        a = c * (d1 + d2) + s1 + s2
        b = c * d1 * d2 + s1 * d2 + s2 * d1
        root = np.sqrt(abs(a * a - 4.0 * b * c))
        eta = (a - root) / (2.0 * c) if a <= 0.0 else 2.0 * b / (a + root)
        if f * eta >= 0.0:
            eta = -f / slope  # a Newton step where the model points the wrong way
        new = x + eta
        step = abs(eta)
        af = abs(f)
        bisect = not (lo < new < hi) or af > f_half
        # rounding level of f: 8u(1 + Σ|z_i² t_i|), the two nearest terms exactly, the
        # others by Cauchy-Schwarz, Σ|z_i² t_i| ≤ (‖z‖² Σ z_i² t_i²)^½; plus a shift of
        # λ by its rounding u|λ| (f' u|λ|, where f is smooth on that scale: off the poles)
        far = max(slope - n1 - n2, 0.0)
        dist = min(abs(d1), abs(d2))
        noise = 8.0 * _EPS * (1.0 + abs(r1) + abs(r2)) + np.sqrt(far_scale * far) \
            + level * (slope if dist > 8.0 * level else far)
        # at the root: |f| within that level, or a step below the resolution of λ there
        if af <= noise or new == x:
            return x
        # converged: a step below roundoff of λ that is also small against the distance
        # to the nearest pole (otherwise a crawl away from a pole of tiny weight), or
        # quadratic convergence predicting the next step below roundoff; or a bracket
        # shrunk to roundoff (the root may lie closer to a pole than the spacing of
        # floating-point numbers there)
        tiny = step <= min(level, 1e-3 * dist) or step * step * step <= predict
        predict = (0.05 * level) * (step * step)
        f_half = 0.5 * af
        x = new
        if bisect:
            # a model step beyond a bracket end that is still the pole (a root closer to
            # the pole than the model resolves): halve the distance in log scale
            reach = np.sqrt((hi - lo) * level)
            if new <= lo and lo == p_lo:
                x = lo + reach
            elif new >= hi and hi == p_hi:
                x = hi - reach
            else:
                x = 0.5 * (lo + hi)
            predict = 0.0
            f_half = np.inf
        if (tiny and not bisect) or hi - lo <= 2.0 * level:
            return x
    return x  # not reached in practice: bisection has shrunk the bracket

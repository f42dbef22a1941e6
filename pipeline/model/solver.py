"""One entry point for every design: :func:`solve` dispatches to the bending model
(:mod:`pipeline.model.bending`, eq. 30) or, for ``coupling = "stretch"`` designs, to the
stretch-bending coupled model (:mod:`pipeline.model.coupled`, eq. 8), and merges their
spectra in batch order.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pipeline._arrays import FloatArray, IntArray
from pipeline.errors import DesignError
from pipeline.model.bending import solve_bending
from pipeline.model.coupled import solve_coupled
from pipeline.model.parameters import METHODS, DesignBatch
from pipeline.model.spectra import ModeLoads, Spectra, signed_sqrt


def solve(
    designs: DesignBatch, *, method: str = "cyclic", mode_shapes: bool = False,
    quadrature_order: int | None = None, load_sets: int = 0, n_sets: int | None = None,
) -> Spectra:
    """All n·μ natural frequencies of every design, with harmonic and set labels (or only
    the lowest ``n_sets`` sets, where the solver can leave the others out).

    Designs with ``coupling = "stretch"`` are solved by
    :func:`pipeline.model.coupled.solve_coupled` (their bending frequencies here, the axial ones
    in :attr:`Spectra.axial_frequency`); the others by the bending model (eq. 30).

    Parameters
    ----------
    designs : B validated designs
    method : "cyclic" (batched, symmetry-reduced) or "dense" (assembled reference)
    mode_shapes : also return tip displacements per blade and nodal diameters
    quadrature_order : Gauss points for the blade integrals (default resolves mode μ)
    load_sets : also the blade loads of the modes of sets 1..load_sets
        (:attr:`Spectra.loads`, for :mod:`pipeline.model.excitation`); not for
        stretch-coupled designs (their entries stay empty; the bending designs of a mixed
        batch keep theirs)
    n_sets : the sets 1..n_sets are wanted, not all μ (default: all). The cyclic
        eigenvalue path then solves only the lowest n_sets·m roots of each harmonic, every
        one bit for bit as in the full solve (docs/model.md §4.4); the dense, mode-shape
        and stretch-coupled paths still return all μ sets, and so does a design with a
        harmonic whose highest root solved is still negative (so that ``n_unstable``
        counts every unstable mode). Sets never overlap in the cyclic path (every
        harmonic's roots interlace with the shared poles), so ``sets_overlap`` does not
        depend on it. At least ``load_sets``.
    """
    if n_sets is not None:
        if isinstance(n_sets, bool) or not isinstance(n_sets, (int, np.integer)) or n_sets < 1:
            raise ValueError(f"n_sets must be an integer >= 1, got {n_sets!r}")
        n_sets = max(int(n_sets), load_sets)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: must be one of {METHODS}")
    check_memory(designs, method, mode_shapes)
    stretch = designs.coupling == "stretch"
    if np.any(stretch):
        return _solve_mixed(designs, stretch, method, mode_shapes, quadrature_order,
                            load_sets, n_sets)
    return solve_bending(designs, method=method, mode_shapes=mode_shapes,
                         quadrature_order=quadrature_order, load_sets=load_sets,
                         n_sets=n_sets)


MEMORY_ENV = "PIPELINE_MAX_MEMORY_GIB"
"""Environment variable that sets the memory one design's solve may take (GiB)."""


def design_memory(designs: DesignBatch, method: str = "cyclic", mode_shapes: bool = False
                  ) -> npt.NDArray[np.float64]:
    """Estimated peak bytes of each design's solve, (B,).

    Dense: the assembled K and M of size nμ (plus the eigensolver's workspace, about five
    such matrices). Cyclic: ⌊n_p/2⌋ + 1 harmonic problems of size mμ (six working copies),
    the n·μ labelled frequencies, and with mode shapes the complex harmonic vectors and
    the tip displacement of all n blades in every mode (n·μ × n).
    """
    n, mu, n_p = (designs.n_blades.astype(np.float64), designs.n_modes.astype(np.float64),
                  designs.n_packets.astype(np.float64))
    size = n * mu
    if method == "dense":
        return 5.0 * 8.0 * size**2 + 24.0 * size
    block = (n / n_p) * mu
    out = (np.floor(n_p / 2) + 1) * 6.0 * 8.0 * block**2 + 24.0 * size
    if mode_shapes:
        out += (np.floor(n_p / 2) + 1) * 2.0 * 16.0 * block**2 + 8.0 * size * n
    stretch = designs.coupling == "stretch"
    return np.where(stretch, 4.0 * out, out)  # the coupled first-order form is twice the size


def memory_limit() -> float:
    """Bytes one design's solve may take: ``$PIPELINE_MAX_MEMORY_GIB``, else half the
    machine's memory."""
    import os

    text = os.environ.get(MEMORY_ENV)
    if text:
        try:
            gib = float(text)
        except ValueError:
            raise DesignError(MEMORY_ENV, text, "a number of GiB") from None
        if not (gib > 0 and np.isfinite(gib)):
            raise DesignError(MEMORY_ENV, text, "a number of GiB > 0")
        return gib * 1024**3
    try:
        import psutil

        return float(psutil.virtual_memory().total) / 2
    except Exception:  # pragma: no cover - psutil ships with distributed
        return 8.0 * 1024**3


def check_memory(designs: DesignBatch, method: str, mode_shapes: bool) -> None:
    """Refuse, before allocating anything, a design whose solve would not fit.

    Raises
    ------
    DesignError
        Naming ``n_blades`` of the largest such design and the estimate.
    """
    need = design_memory(designs, method, mode_shapes)
    limit = memory_limit()
    if np.any(need > limit):
        i = int(np.argmax(need))
        raise DesignError(
            "n_blades", int(designs.n_blades[i]),
            f"small enough to solve: with n_modes={int(designs.n_modes[i])}, "
            f"method={method}{', mode shapes' if mode_shapes else ''} one design needs "
            f"about {need[i] / 1024**3:.1f} GiB, more than the {limit / 1024**3:.1f} GiB "
            f"allowed (set {MEMORY_ENV} to raise the limit)", i)


def _solve_mixed(
    designs: DesignBatch, stretch: npt.NDArray[np.bool_], method: str, mode_shapes: bool,
    quadrature_order: int | None, load_sets: int = 0, n_sets: int | None = None,
) -> Spectra:
    """Bending-only designs by the bending model (with their loads and only the sets
    wanted, as in a batch of their own), stretch-coupled ones by
    :func:`pipeline.model.coupled.solve_coupled`;
    the bending spectra merged in batch order, the axial ones kept apart."""
    if mode_shapes:
        raise DesignError("coupling", "stretch", "none when mode shapes are requested "
                          "(mode shapes of the coupled model are not implemented)")
    pieces: list[tuple[IntArray, Spectra, list[FloatArray]]] = []
    plain = np.flatnonzero(~stretch)
    if plain.size:
        sub = solve(designs.take(plain), method=method, quadrature_order=quadrature_order,
                    load_sets=load_sets, n_sets=n_sets)
        pieces.append((plain, sub, [np.empty(0)] * plain.size))
    coupled_at = np.flatnonzero(stretch)
    c = solve_coupled(designs.take(coupled_at), designs.slenderness[coupled_at], method=method,
                      quadrature_order=quadrature_order)
    axial = [c.axial_frequency[c.axial_offsets[i]:c.axial_offsets[i + 1]]
             for i in range(coupled_at.size)]
    pieces.append((coupled_at, c.bending, axial))
    return _concat_spectra(pieces, len(designs))


def _concat_spectra(
    pieces: list[tuple[IntArray, Spectra, list[FloatArray]]], n_designs: int
) -> Spectra:
    """Spectra of sub-batches (positions, spectra, axial frequencies) in batch order."""
    counts = np.zeros(n_designs, dtype=np.int64)
    axial_counts = np.zeros(n_designs, dtype=np.int64)
    for index, spec, axial in pieces:
        counts[index] = np.diff(spec.offsets)
        axial_counts[index] = [a.size for a in axial]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    axial_offsets = np.concatenate([[0], np.cumsum(axial_counts)])
    total = int(offsets[-1])
    out: dict[str, np.ndarray] = {"eigenvalue": np.empty(total),
                                  "harmonic": np.empty(total, dtype=np.int64),
                                  "set": np.empty(total, dtype=np.int64)}
    axial_frequency = np.empty(int(axial_offsets[-1]))
    stable = np.ones(n_designs, dtype=bool)
    overlap = np.zeros(n_designs, dtype=bool)
    # the loads of the pieces that have them (the bending designs of a mixed batch)
    loaded = [(index, spec.loads) for index, spec, _ in pieces
              if spec.loads is not None and spec.load_class is not None]
    load_class = np.full(total, -1, dtype=np.int64) if loaded else None
    for index, spec, axial in pieces:
        dest = np.repeat(offsets[index], counts[index]) + (
            np.arange(int(counts[index].sum())) - np.repeat(spec.offsets[:-1], counts[index]))
        for name, arr in out.items():
            arr[dest] = getattr(spec, name)
        if load_class is not None and spec.load_class is not None:
            load_class[dest] = spec.load_class
        stable[index] = spec.stable
        overlap[index] = spec.sets_overlap
        for i, a in zip(index, axial, strict=True):
            axial_frequency[axial_offsets[i]:axial_offsets[i + 1]] = a
    loads = None
    if loaded:
        loads = ModeLoads([(index[rows], part) for index, source in loaded
                           for rows, part in source.pairs()], n_designs,
                          loaded[0][1].load_sets)
    return Spectra(offsets=offsets, frequency=signed_sqrt(out["eigenvalue"]),
                   eigenvalue=out["eigenvalue"], harmonic=out["harmonic"], set=out["set"],
                   stable=stable, sets_overlap=overlap, axial_offsets=axial_offsets,
                   axial_frequency=axial_frequency, loads=loads, load_class=load_class)

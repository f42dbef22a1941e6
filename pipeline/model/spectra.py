"""The spectrum type shared by the bending and the coupled solvers.

:class:`Spectra` holds the natural frequencies of a batch of designs, ragged (designs may
differ in n·μ): flat arrays with ``offsets`` as in an Arrow list array, so design ``i``
owns ``frequency[offsets[i]:offsets[i+1]]``, with the packet harmonic and set label of
each frequency and, optionally, mode shapes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from pipeline._arrays import ComplexArray, FloatArray, IntArray
from pipeline.model.kernels import ScanSource


class LoadPart(Protocol):
    """Blade loads of the modes of some designs (rows 0..b−1 of the part)."""

    width: IntArray
    """(b,) length L of each row's load vectors (m, or n for loads over all blades)."""

    def take(self, row: IntArray, position: IntArray) -> ComplexArray:
        """Loads (u, max L) of mode ``position[i]`` of row ``row[i]``; NaN rows for modes
        without loads, NaN columns past a row's width."""
        ...

    def scan_source(self, row: IntArray) -> ScanSource:
        """The loads of rows ``row`` for :func:`pipeline.model.kernels.excited_scan`."""
        ...


class StoredLoads:
    """A :class:`LoadPart` of computed loads, (b, N, L) with NaN rows for modes without."""

    def __init__(self, loads: ComplexArray):
        self.loads = loads
        self.width = np.full(loads.shape[0], loads.shape[2], dtype=np.int64)

    def take(self, row: IntArray, position: IntArray) -> ComplexArray:
        return self.loads[row, position]

    def scan_source(self, row: IntArray) -> ScanSource:
        return ScanSource(self.loads[row])


class ModeLoads:
    """Blade loads of the modes of a batch, from the parts that computed them.

    The cyclic solver's part computes a mode's loads only when asked
    (:class:`pipeline.model.bending.CyclicLoads`): the excitation metrics need few.

    Parameters
    ----------
    parts : list of (design positions (b,), part)
    n_designs : B
    load_sets : modes of sets 1..load_sets have loads (cyclic parts; all for loads over
        all blades)
    """

    def __init__(self, parts: list[tuple[IntArray, LoadPart]], n_designs: int,
                 load_sets: int):
        self.parts = [p for _, p in parts]
        self.load_sets = int(load_sets)
        self.part_of = np.full(n_designs, -1, dtype=np.int64)
        self.row_of = np.full(n_designs, -1, dtype=np.int64)
        self.width = np.zeros(n_designs, dtype=np.int64)
        for j, (index, part) in enumerate(parts):
            self.part_of[index] = j
            self.row_of[index] = np.arange(index.shape[0])
            self.width[index] = part.width

    def take(self, design: IntArray, position: IntArray) -> ComplexArray:
        """Loads (u, max L) of mode ``position[i]`` (0-based in the design's spectrum) of
        design ``design[i]``; NaN where a mode has none or past a design's width."""
        design = np.asarray(design, dtype=np.int64)
        position = np.asarray(position, dtype=np.int64)
        width = int(self.width[design].max()) if design.size else 0
        out = np.full((design.shape[0], width), np.nan + 0j)
        for sel, part in self._by_part(design):
            got = part.take(self.row_of[design[sel]], position[sel])
            out[sel, :got.shape[1]] = got
        return out

    def _by_part(self, design: IntArray) -> Iterator[tuple[IntArray, LoadPart]]:
        """(positions in ``design``, their part) for each part holding some of
        ``design``; designs without loads are left out."""
        part = self.part_of[design]
        for j in np.unique(part):
            if j >= 0:
                yield np.flatnonzero(part == j), self.parts[int(j)]

    def gather(self, design: IntArray, position: IntArray) -> ComplexArray:
        """Loads (b, G, max L) of modes ``position`` (b, G) of designs ``design`` (b,);
        position −1 (padding) and modes without loads give NaN rows."""
        rows, cols = np.nonzero(position >= 0)
        width = int(self.width[design].max()) if design.size else 0
        out = np.full((*position.shape, width), np.nan + 0j)
        if rows.size:
            got = self.take(design[rows], position[rows, cols])
            out[rows, cols, :got.shape[1]] = got
        return out

    def scan_sources(self, design: IntArray) -> Iterator[tuple[IntArray, ScanSource]]:
        """The loads of designs ``design`` (b,) for
        :func:`pipeline.model.kernels.excited_scan`, part by part: (positions in
        ``design``, their source); designs without loads are left out."""
        for sel, part in self._by_part(design):
            yield sel, part.scan_source(self.row_of[design[sel]])

    def pairs(self) -> list[tuple[IntArray, LoadPart]]:
        """The (design positions (b,), part) pairs this was made of, each part's designs
        in its row order: ``ModeLoads(pairs, ...)`` rebuilds it, and a sub-batch's loads
        move into their parent batch as ``[(where[index], part) for index, part in
        pairs]``."""
        out = []
        for j, part in enumerate(self.parts):
            local = np.flatnonzero(self.part_of == j)
            out.append((local[np.argsort(self.row_of[local], kind="stable")], part))
        return out

    def design(self, i: int, n_modes: int) -> ComplexArray:
        """All loads (N, L) of design ``i`` (N = ``n_modes``)."""
        loads = self.take(np.full(n_modes, i), np.arange(n_modes))
        return loads[:, :int(self.width[i])]


@dataclass(frozen=True)
class Spectra:
    """Natural frequencies of B designs, ascending per design.

    Attributes
    ----------
    offsets : (B+1,)
        Design i owns entries offsets[i]:offsets[i+1] (n_blades·n_modes of them, or
        n_blades·K when only the sets 1..K were solved).
    frequency : (T,)
        Signed dimensionless frequencies ωT: sqrt(ω²), or −sqrt(−ω²) where ω² < 0.
    eigenvalue : (T,)
        ω².
    harmonic : (T,)
        Packet harmonic index h in 0..⌊n_p/2⌋ (packet-level nodal diameter).
    set : (T,)
        1-based frequency set (family of the s-th single-blade mode).
    stable : (B,)
        False when any ω² < 0 (static divergence).
    sets_overlap : (B,)
        True when some set's highest frequency exceeds the next set's lowest.
    nodal_diameter : (T,) or None
        Blade-level nodal diameter (dominant spatial harmonic over the n blades, folded
        to 0..⌊n/2⌋), when mode shapes were requested.
    tip_shapes : list of B arrays (N_i, n_i) or None
        Tip displacement of every blade in each mode (real, max |u| = 1).
    loads : ModeLoads or None
        Blade loads q_rj = ∫₀¹ w_rj dξ of the modes (:mod:`pipeline.model.excitation`),
        when requested, computed on demand: for the cyclic path the L = m loads c_b of
        packet 0 of a travelling wave of class t (packet p carries e^{−2πitp/n_p} c),
        NaN rows for modes of sets not requested; for the dense path the L = n loads of
        every blade.
    load_class : (T,) or None
        The class t ∈ 0..n_p−1 of each mode's packet load, −1 for loads over all blades.
    axial_offsets, axial_frequency : (B+1,), (T_a,) or None
        Axial-dominated frequencies of stretch-coupled designs (none for the others),
        kept apart from the bending sets (:mod:`pipeline.model.coupled`).
    """

    offsets: IntArray
    frequency: FloatArray
    eigenvalue: FloatArray
    harmonic: IntArray
    set: IntArray
    stable: npt.NDArray[np.bool_]
    sets_overlap: npt.NDArray[np.bool_]
    nodal_diameter: IntArray | None = None
    tip_shapes: list[FloatArray] | None = None
    loads: ModeLoads | None = None
    load_class: IntArray | None = None
    axial_offsets: IntArray | None = None
    axial_frequency: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def axial(self, i: int) -> FloatArray:
        """Axial-dominated frequencies of design ``i`` (empty for bending-only designs)."""
        if self.axial_offsets is None or self.axial_frequency is None:
            return np.empty(0)
        return self.axial_frequency[int(self.axial_offsets[i]):int(self.axial_offsets[i + 1])]

    def design(self, i: int) -> dict[str, npt.NDArray[np.generic]]:
        """Arrays of design ``i``: frequency, eigenvalue, harmonic, set (+ shapes)."""
        sl = slice(int(self.offsets[i]), int(self.offsets[i + 1]))
        out: dict[str, npt.NDArray[np.generic]] = {
            "frequency": self.frequency[sl], "eigenvalue": self.eigenvalue[sl],
            "harmonic": self.harmonic[sl], "set": self.set[sl],
        }
        if self.nodal_diameter is not None:
            out["nodal_diameter"] = self.nodal_diameter[sl]
        if self.tip_shapes is not None:
            out["tip_shapes"] = self.tip_shapes[i]
        if self.loads is not None and self.load_class is not None:
            out["packet_load"] = self.loads.design(i, sl.stop - sl.start)
            out["load_class"] = self.load_class[sl]
        return out

    def rectangular(self) -> Iterator[tuple[IntArray, FloatArray, IntArray, IntArray]]:
        """Groups of designs with equal spectrum length N.

        Yields
        ------
        index : (b,) design positions; frequency, harmonic, set : (b, N)
        """
        counts = np.diff(self.offsets)
        if counts.size and np.all(counts == counts[0]):  # one length: reshaped views
            n = int(counts[0])
            index = np.arange(counts.size)
            span = slice(int(self.offsets[0]), int(self.offsets[-1]))
            yield (index, self.frequency[span].reshape(-1, n),
                   self.harmonic[span].reshape(-1, n), self.set[span].reshape(-1, n))
            return
        for n in np.unique(counts):
            index = np.flatnonzero(counts == n)
            rows = self.offsets[index][:, None] + np.arange(n)
            yield index, self.frequency[rows], self.harmonic[rows], self.set[rows]


def signed_sqrt(eigenvalue: FloatArray) -> FloatArray:
    """sqrt(ω²) where ω² ≥ 0, −sqrt(−ω²) where ω² < 0."""
    out = np.abs(eigenvalue)
    np.sqrt(out, out=out)
    return np.copysign(out, eigenvalue, out=out)

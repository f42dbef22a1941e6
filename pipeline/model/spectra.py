"""The spectrum type shared by the bending and the coupled solvers.

:class:`Spectra` holds the natural frequencies of a batch of designs, ragged (designs may
differ in n·μ): flat arrays with ``offsets`` as in an Arrow list array, so design ``i``
owns ``frequency[offsets[i]:offsets[i+1]]``, with the packet harmonic and set label of
each frequency and, optionally, mode shapes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Spectra:
    """Natural frequencies of B designs, ascending per design.

    Attributes
    ----------
    offsets : (B+1,)
        Design i owns entries offsets[i]:offsets[i+1] (n_blades·n_modes of them).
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
    packet_load : list of B arrays (N_i, L_i) complex, or None
        Blade loads q_rj = ∫₀¹ w_rj dξ of each mode (:mod:`pipeline.model.excitation`),
        when requested: for the cyclic path the L = m loads c_b of packet 0 of a
        travelling wave of class t (packet p carries e^{−2πitp/n_p} c), NaN rows for modes
        of sets not requested; for the dense path the L = n loads of every blade.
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
    packet_load: list[npt.NDArray[np.complex128]] | None = None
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
        if self.packet_load is not None and self.load_class is not None:
            out["packet_load"] = self.packet_load[i]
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

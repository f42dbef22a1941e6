"""The modal model: from design parameters to labelled natural frequencies.

The workflow, bottom up (each module uses only those before it)::

    parameters   DesignBatch, make_designs: validated designs, one array per field
    units        engineering units: metres, pascals, rpm, N/m onto γ, δ, β, ξ; T and Hz
    section      taper laws EI(ξ), ρA(ξ) and the centrifugal tension g(ξ) (eq. 17)
    symmetric    compiled eigen-decomposition of many small symmetric matrices
    basis        assumed functions per blade: cantilever modes or the enriched basis
    blade        blade matrices M, K, K^G and the spring-point values (eqs. 18-21)
    assembly     cyclic reduction: harmonic problems, path modes, mirror splits
    kernels      compiled per-root / per-design loops: eigenvector loads, the SAFE scan
    secular      batched diagonal-plus-rank-one eigenvalues (the fast path)
    spectra      Spectra: frequencies with harmonic and set labels, ragged per design
    bending      the bending model (eq. 30), cyclic and dense (also blade loads of the modes)
    excitation   engine-order force factors F_k of mode groups (SAFE / interference)
    coupled      the stretch-bending model with Coriolis terms (eq. 8)
    solver       solve(): one call for any mix of designs

Typical use::

    from pipeline.model import make_designs, solve
    designs = make_designs(n_blades=48, n_packets=8, speed=[0.0, 5.0])
    spectra = solve(designs)               # Spectra, two designs
    spectra.design(1)["frequency"]         # ωT of the second design, ascending

In engineering units (:mod:`pipeline.model.units`)::

    from pipeline.model.units import physical_designs
    designs, physical = physical_designs(blade_length="0.5 m", chord="0.1 m",
        thickness="10 mm", youngs_modulus="210 GPa", density="7850 kg/m^3",
        disc_radius="0.8 m", rpm="3000 rpm")
    physical.time_scale_s                  # T = sqrt(ρ₀l⁴/EI₀), s
    physical.hertz([solve(designs).design(0)["frequency"]])  # Hz
"""

from pipeline.model.parameters import (
    BASES,
    COUPLINGS,
    FIELDS,
    PARAMETER_NAMES,
    DesignBatch,
    designs_from_frame,
    make_designs,
)
from pipeline.model.solver import solve
from pipeline.model.spectra import Spectra

__all__ = ["BASES", "COUPLINGS", "FIELDS", "PARAMETER_NAMES", "DesignBatch", "Spectra",
           "designs_from_frame", "make_designs", "solve"]

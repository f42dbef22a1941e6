"""Regenerate the golden files: ``python -m tests.regenerate_golden``.

Two files: the full spectra of a few designs (``golden/spectra.json``) and the definition
hashes of the shipped studies (``golden/study_hashes.txt``; the physical steam-row
studies are pinned by their own tests).

Run it only after a deliberate change to the numerics, and say in the commit why the
golden values moved.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.model.parameters import make_designs
from pipeline.model.solver import solve

GOLDEN = Path(__file__).parent / "golden" / "spectra.json"

DESIGNS = [
    {},  # the defaults: Table 2 parameters, enriched basis
    {"basis": "cantilever", "n_modes": 5, "thickness_taper": 0.5, "width_taper": 0.5},
    {"n_blades": 24, "n_packets": 4, "speed": 8.0, "hub_radius": 2.0, "shroud_position": 0.7,
     "thickness_taper": 0.3, "width_taper": 0.6, "n_modes": 8},
    {"n_blades": 21, "n_packets": 7, "speed": 0.0, "disc_stiffness": 2e5,
     "shroud_stiffness": 20.0, "basis": "cantilever", "n_modes": 8},
]


def compute() -> list[dict[str, object]]:
    """Full spectra of the golden designs, as JSON-ready dicts."""
    out = []
    for params in DESIGNS:
        s = solve(make_designs(**params))
        one = s.design(0)
        out.append({"parameters": params,
                    "frequency": [float(f) for f in one["frequency"]],
                    "harmonic": [int(h) for h in one["harmonic"]],
                    "set": [int(k) for k in one["set"]]})
    return out


STUDY_HASHES = Path(__file__).parent / "golden" / "study_hashes.txt"


def study_hashes() -> dict[str, str]:
    """Definition hash of every shipped study and search file but the physical ones."""
    from pipeline.grid import load_study
    from pipeline.search import is_search_file, load_search

    studies = Path(__file__).resolve().parents[1] / "studies"
    return {p.name: (load_search(p) if is_search_file(p) else load_study(p)).definition_hash
            for p in sorted(studies.glob("*.toml")) if "steam-row" not in p.name}


def main() -> None:
    STUDY_HASHES.write_text("".join(f"{k} {v}\n" for k, v in study_hashes().items()))
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({"regenerate": "python -m tests.regenerate_golden",
                                  "designs": compute()}, indent=1))
    print(f"wrote {GOLDEN} ({len(DESIGNS)} designs, numpy {np.__version__})")


if __name__ == "__main__":
    main()

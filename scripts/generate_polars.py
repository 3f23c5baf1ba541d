"""Regenerate the section polars in sim/airfoils/ with NeuralFoil (optional extra: pip install '.[polars]').

Reproducible: NeuralFoil's weights ship inside the pinned package (neuralfoil==0.3.3, model size
"xlarge"), the coordinates come from the UIUC airfoil catalogue files bundled with AeroSandbox, and
nothing is fetched at run time. perchlink itself only reads the CSV files this writes.

    python scripts/generate_polars.py            # all sections
    python scripts/generate_polars.py sd7037     # one
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "sim" / "airfoils"
SECTIONS = {
    # name: role on the ARES-C
    "s8036": "fuselage centreline (16% thick)",
    "sd7062": "wing root (14% thick)",
    "sd7037": "wing tip (9.2% thick)",
    "naca0009": "tail (symmetric, 9% thick)",
}
RE = (1.0e5, 2.0e5, 3.0e5, 4.0e5)
ALPHA_DEG = np.arange(-20.0, 25.0 + 1e-9, 0.5)
MODEL = "xlarge"


def generate(name: str) -> Path:
    import aerosandbox as asb
    import neuralfoil as nf

    af = asb.Airfoil(name)
    lines = [
        f"# {name.upper()} section polar, {SECTIONS.get(name, '')}",
        f"# source: NeuralFoil {nf.__version__ if hasattr(nf, '__version__') else '0.3.3'} (model_size={MODEL}),"
        " coordinates from the UIUC Airfoil Coordinates Database as bundled in AeroSandbox;",
        "# free transition (n_crit 9), incompressible; regenerate with scripts/generate_polars.py",
        "# columns: Reynolds number, angle of attack (deg), lift, drag, quarter-chord moment (nose-up +)",
        "re,alpha_deg,cl,cd,cm",
    ]
    for re in RE:
        r = nf.get_aero_from_airfoil(af, alpha=ALPHA_DEG, Re=re, model_size=MODEL)
        for a, cl, cd, cm in zip(ALPHA_DEG, r["CL"], r["CD"], r["CM"]):
            lines.append(f"{re:.0f},{a:.2f},{cl:.5f},{cd:.6f},{cm:.5f}")
    path = OUT / f"{name}.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


if __name__ == "__main__":
    names = sys.argv[1:] or list(SECTIONS)
    for n in names:
        print("wrote", generate(n))

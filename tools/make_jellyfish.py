"""Write the default agent, ``scenes/agents/jellyfish.yaml``: a closed jellyfish bell.

Eight bicubic patches: four quadrants of the exumbrella (apex to rim) and four of the
subumbrella (rim back up into the bell's cavity). Each patch is a meridian profile (a cubic in
(r, z)) swept by the cubic quarter-circle, so it is exactly bicubic. Profiles meet the rim with
vertical tangents and the quarter circles meet tangent-continuously, so the closed surface is
G1 across every seam. The whole bell is scaled to the volume of a neutrally buoyant 100 kg body
(MODEL.md section 9: 100 / 1020 m^3).

K = 8 actuated groups: four rim groups (the 3 x 3 block of control points around each rim seam
corner: rim row and its neighbours above and below, the seam column and its neighbours) and four
shoulder groups (the seam column of the exumbrella's second row and its two neighbours). Positive
``a`` moves every group inward (a contraction): rim groups rotate about the local azimuthal axis
(the rim sweeps in and down, away from the apex), shoulder groups about its opposite.

    python tools/make_jellyfish.py [-o scenes/agents/jellyfish.yaml]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchagent.agent import tessellate, unique_points  # noqa: E402
from torchagent.bezier import quarter_circle  # noqa: E402
from torchagent.config import DEFAULT_DRAG, DEFAULT_LIFT  # noqa: E402
from torchagent.mass import mass_properties  # noqa: E402

MASS = 100.0
RHO = 1020.0

# Meridian profiles (r, z) for a unit rim radius: exumbrella from the apex down to the rim,
# subumbrella from the rim (a short velum lip going down) back up to the inner pole.
TOP = [(0.0, 0.75), (0.55, 0.75), (1.0, 0.45), (1.0, 0.0)]
BOTTOM = [(1.0, 0.0), (1.0, -0.12), (0.55, 0.25), (0.0, 0.25)]


def patches(scale: float = 1.0) -> np.ndarray:
    """``[8, 4, 4, 3]``: patches 0-3 exumbrella quadrants, 4-7 subumbrella quadrants."""
    out = np.zeros((8, 4, 4, 3))
    for layer, profile in enumerate((TOP, BOTTOM)):
        for q in range(4):
            arc = quarter_circle(q * math.pi / 2)  # [4, 2]
            for i, (r, z) in enumerate(profile):
                for j in range(4):
                    out[layer * 4 + q, i, j] = [r * arc[j, 0], r * arc[j, 1], z]
    return out * scale


def groups() -> list[dict]:
    out = []
    for q in range(4):  # rim seam at angle q * 90 deg, between quadrant q-1 (j=3) and q (j=0)
        left, right = (q - 1) % 4, q
        pts = []
        for top_row in (2, 3):
            pts += [[right, top_row, 0], [right, top_row, 1], [left, top_row, 2], [left, top_row, 3]]
        for bot_row in (0, 1):
            pts += [[4 + right, bot_row, 0], [4 + right, bot_row, 1], [4 + left, bot_row, 2], [4 + left, bot_row, 3]]
        ang = q * math.pi / 2
        azimuthal = [round(-math.sin(ang), 12), round(math.cos(ang), 12), 0.0]
        out.append({"name": f"rim_{q * 90}", "axis": azimuthal, "points": pts})
    for q in range(4):
        left, right = (q - 1) % 4, q
        pts = [[right, 1, 0], [right, 1, 1], [left, 1, 2], [left, 1, 3]]
        ang = q * math.pi / 2
        out.append({"name": f"shoulder_{q * 90}", "axis": [round(math.sin(ang), 12), round(-math.cos(ang), 12), 0.0],
                    "points": pts})
    return out


def symmetries() -> list:
    """The bell's dihedral group about its axis, less the identity: quarter turns and the four
    mirrors (through the seams and through the quadrants' middles), as body-frame matrices."""
    mats = []
    for q in (1, 2, 3):
        c, s = round(math.cos(q * math.pi / 2)), round(math.sin(q * math.pi / 2))
        mats.append([[float(c), float(-s), 0.0], [float(s), float(c), 0.0], [0.0, 0.0, 1.0]])
    for m in ([[1, 0], [0, -1]], [[-1, 0], [0, 1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]]):
        mats.append([[float(m[0][0]), float(m[0][1]), 0.0], [float(m[1][0]), float(m[1][1]), 0.0], [0.0, 0.0, 1.0]])
    return mats


def volume(ctrl: np.ndarray, resolution: int = 24) -> float:
    pts, index = unique_points(ctrl)
    tess = tessellate(index, len(pts), resolution)
    return mass_properties(tess.grid @ pts, tess.triangles).volume


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default=str(Path(__file__).resolve().parents[1] / "scenes/agents/jellyfish.yaml"))
    args = ap.parse_args()
    target = MASS / RHO
    scale = (target / volume(patches(1.0))) ** (1.0 / 3.0)
    ctrl = np.round(patches(scale), 6)
    doc = {
        "name": "jellyfish",
        "mass": MASS,
        "axis": [0.0, 0.0, 1.0],
        "patches": ctrl.tolist(),
        "groups": groups(),
        "drag": DEFAULT_DRAG,
        "lift": DEFAULT_LIFT,
        "symmetries": symmetries(),
    }
    header = (f"# Default agent: a closed jellyfish bell of 8 bicubic Bezier patches, K = 8 actuated groups.\n"
              f"# Written by tools/make_jellyfish.py; rim radius {scale:.4f} m, volume {volume(ctrl):.5f} m^3\n"
              f"# (neutrally buoyant at {MASS:g} kg in water of {RHO:g} kg/m^3). Positive a = contraction.\n")
    Path(args.output).write_text(header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    print(f"wrote {args.output}: rim radius {scale:.4f} m, volume {volume(ctrl):.5f} m^3 (target {target:.5f})")


if __name__ == "__main__":
    main()

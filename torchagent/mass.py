"""Mass properties of a closed triangle mesh of uniform density (MODEL.md section 3).

Divergence theorem, as in Mirtich 1996: the solid is the signed sum of the tetrahedra spanned
by the origin and each outward-oriented triangle, and each tetrahedron's volume, first and
second moments have closed forms. Exact for the polyhedron; for a tessellated curved surface
the error is that of the tessellation (second order in the element size).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MassProperties:
    volume: float
    centre: np.ndarray  # [3]
    inertia: np.ndarray  # [3, 3] about the centre of mass
    density: float


def mass_properties(vertices: np.ndarray, triangles: np.ndarray, *, mass: float | None = None,
                    density: float | None = None) -> MassProperties:
    """``vertices: [V, 3]``, ``triangles: [T, 3]`` (counter-clockwise seen from outside).

    Give ``mass`` (density = mass / volume) or ``density`` (default 1). A mesh oriented inward
    gives a negative volume; callers check the sign.
    """
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed tetra volume
    volume = det.sum() / 6.0
    if abs(volume) < 1e-300:
        return MassProperties(0.0, np.zeros(3), np.zeros((3, 3)), 0.0)
    first = (det[:, None] * (a + b + c)).sum(0) / 24.0  # integral of x dV
    centre = first / volume
    s = a + b + c
    # integral of x x^T over a tetra with a vertex at the origin: det/120 (sum v v^T + s s^T)
    second = np.einsum("t,tij->ij", det, (np.einsum("ti,tj->tij", a, a) + np.einsum("ti,tj->tij", b, b)
                                          + np.einsum("ti,tj->tij", c, c) + np.einsum("ti,tj->tij", s, s))) / 120.0
    if density is None:
        density = 1.0 if mass is None else mass / volume
    m = density * volume
    cov = density * second - m * np.outer(centre, centre)  # second moment about the centre
    inertia = np.trace(cov) * np.eye(3) - cov
    return MassProperties(float(volume), centre, inertia, float(density))

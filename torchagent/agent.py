"""The agent as tensors: control net, actuated groups, tessellation and mass properties.

MODEL.md section 1. The control points of the bicubic patches are deduplicated by position,
so a point shared by several patches is one point and moves as one (C0 by construction).
Each actuated group swings rigidly about its own axis through the rest centre of mass, which
keeps the colinear tangent triples across seams colinear (G1), when the group holds them.

Everything here is expressed in the *body frame*: origin at the rest centre of mass, axes those
of the agent file. **[decision]** Like the paper's constant ``I0``, positions relative to the
centre of mass ``x_i`` (eq. 6) are taken relative to the rest centre of mass; the small shift of
the centre of mass while the body deforms is not modelled.

Because a group's points move as ``c = c0 + (cos phi - 1) r_perp + sin phi (axis x r)``, every
surface sample (a linear function of the control points) is an affine function of the 2K numbers
``[cos phi_k - 1, sin phi_k]``. :class:`AgentModel` stores that as one basis matrix so the
deformed geometry of a whole batch is one matmul (see :mod:`torchagent.deform`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from .bezier import patch_weights
from .mass import MassProperties, mass_properties
from .reading import ConfigError

if TYPE_CHECKING:
    from .config import AgentConfig

MASS_RESOLUTION = 24  # grid per patch for volume, centre of mass and inertia


@dataclass(frozen=True)
class Tessellation:
    """Fixed weights from unique control points to surface samples (numpy, float64).

    ``grid: [F*(n+1)^2, P]`` surface points at the grid nodes of every patch,
    ``centre: [E, P]`` element centres, ``corners: [E, 4]`` grid-node indices of each quad
    element (counter-clockwise in (u, v), so ``(c2-c0) x (c3-c1)`` is the outward area vector),
    ``triangles: [2E, 3]`` the closed triangle mesh over the grid nodes.
    """

    resolution: int
    grid: np.ndarray
    centre: np.ndarray
    corners: np.ndarray
    triangles: np.ndarray
    element_patch: np.ndarray  # [E] which patch each element lies on


def unique_points(patches: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident control points. ``patches: [F, 4, 4, 3]`` -> ``(points [P, 3], index [F, 4, 4])``."""
    flat = patches.reshape(-1, 3)
    points: list[np.ndarray] = []
    index = np.empty(len(flat), dtype=np.int64)
    for n, p in enumerate(flat):
        for m, q in enumerate(points):
            if np.max(np.abs(p - q)) <= tol:
                index[n] = m
                break
        else:
            index[n] = len(points)
            points.append(p)
    return np.asarray(points), index.reshape(patches.shape[:3])


def tessellate(index: np.ndarray, n_points: int, resolution: int) -> Tessellation:
    """Weights of a ``resolution x resolution`` quad grid on every patch."""
    n = resolution
    n_patches = index.shape[0]
    g = np.linspace(0.0, 1.0, n + 1)
    gu, gv = np.meshgrid(g, g, indexing="ij")
    c = (np.arange(n) + 0.5) / n
    cu, cv = np.meshgrid(c, c, indexing="ij")
    wg = patch_weights(gu.ravel(), gv.ravel()).reshape(-1, 16)  # [(n+1)^2, 16]
    wc = patch_weights(cu.ravel(), cv.ravel()).reshape(-1, 16)  # [n^2, 16]
    nodes = (n + 1) ** 2
    grid = np.zeros((n_patches * nodes, n_points))
    centre = np.zeros((n_patches * n * n, n_points))
    corners, triangles, element_patch = [], [], []
    for f in range(n_patches):
        idx = index[f].ravel()
        for s in range(16):
            grid[f * nodes:(f + 1) * nodes, idx[s]] += wg[:, s]
            centre[f * n * n:(f + 1) * n * n, idx[s]] += wc[:, s]
        for i in range(n):
            for j in range(n):
                a = f * nodes + i * (n + 1) + j
                quad = [a, a + n + 1, a + n + 2, a + 1]  # (i,j) (i+1,j) (i+1,j+1) (i,j+1)
                corners.append(quad)
                triangles += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
                element_patch.append(f)
    return Tessellation(n, grid, centre, np.asarray(corners), np.asarray(triangles), np.asarray(element_patch))


def coefficient_tables(config: AgentConfig) -> tuple[np.ndarray, np.ndarray]:
    """The agent file's ``drag`` and ``lift`` tables as ``[R, 2]`` rows (radians, coefficient), on the host."""
    return tuple(np.stack([np.radians(t[:, 0]), t[:, 1]], 1) for t in (config.drag, config.lift))


def _group_of_point(config: AgentConfig, index: np.ndarray, n_points: int) -> np.ndarray:
    """``[P]`` the actuated group of every unique control point, or -1; a point in two groups is
    a ConfigError naming the second."""
    group_of_point = -np.ones(n_points, dtype=np.int64)
    for k, g in enumerate(config.groups):
        for (f, i, j) in g.points:
            p = index[f, i, j]
            if group_of_point[p] not in (-1, k):
                raise ConfigError(config.source, f"groups[{k}].points",
                                  f"control point [{f}, {i}, {j}] already belongs to group "
                                  f"{config.groups[group_of_point[p]].name!r}")
            group_of_point[p] = k
    return group_of_point


def _deformation_basis(tess: Tessellation, ctrl: np.ndarray, group_of_point: np.ndarray,
                       axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The element geometry's rest and its change per ``[cos phi_k - 1, sin phi_k]``: ``(rest
    [E, 9], basis [2K, E, 9])``, the 9 numbers the element centre and the quad's two diagonals.
    ``ctrl: [P, 3]`` the control points from the rest centre of mass, ``axes: [K, 3]``."""
    K = len(axes)
    # Per group, the control-point displacement basis: cos term (perpendicular part, -r_perp
    # at phi = pi...) and sin term (axis x r), Rodrigues' formula split by powers of phi.
    disp_cos = np.zeros((K, len(ctrl), 3))
    disp_sin = np.zeros((K, len(ctrl), 3))
    for p, k in enumerate(group_of_point):
        if k < 0:
            continue
        a, r = axes[k], ctrl[p]
        disp_cos[k, p] = r - a * (a @ r)
        disp_sin[k, p] = np.cross(a, r)
    corners = tess.corners
    diag1 = tess.grid[corners[:, 2]] - tess.grid[corners[:, 0]]  # [E, P]
    diag2 = tess.grid[corners[:, 3]] - tess.grid[corners[:, 1]]
    maps = (tess.centre, diag1, diag2)
    rest = np.concatenate([m @ ctrl for m in maps], axis=1)  # [E, 9]
    basis = np.concatenate([
        np.concatenate([np.einsum("ep,kpc->kec", m, d) for m in maps], axis=2)
        for d in (disp_cos, disp_sin)
    ], axis=0)  # [2K, E, 9]
    return rest, basis


class AgentModel:
    """The agent's fixed tensors for simulation, on one device and dtype.

    Attributes (E elements, P unique control points, K actuated groups):
      ``mass`` float, ``inertia: [3, 3]`` (rest shape, body frame), ``inertia_inv: [3, 3]``,
      ``axis: [3]`` principal (apex) direction, ``body_length`` float (largest rest extent),
      ``ctrl_rest: [P, 3]`` control points relative to the rest centre of mass,
      ``group_of_point: [P]`` group index or -1, ``group_axes: [K, 3]``,
      ``geom_rest: [9*E]`` rest element centres and the two quad diagonals, as 9 component
      planes of E values, ``geom_basis: [2K, 9*E]`` change of those per ``[cos phi - 1, sin phi]``,
      ``centre_basis: [2K, 3*E]`` the centre part alone (for the deformation velocities),
      ``drag_table``, ``lift_table``: ``[R, 2]`` (radians, coefficient).
    """

    def __init__(self, config: AgentConfig, *, resolution: int = 4, dtype=torch.float32, device="cpu"):
        self.config = config
        self.resolution = resolution
        self.dtype, self.device = dtype, torch.device(device)
        points, index = unique_points(config.patches)
        self.index = index
        tess = tessellate(index, len(points), resolution)
        self.tess = tess

        nodes = tess.grid @ points
        # Mass properties on a fine tessellation, whatever the force resolution.
        fine = tess if resolution >= MASS_RESOLUTION else tessellate(index, len(points), MASS_RESOLUTION)
        props = mass_properties(fine.grid @ points, fine.triangles, mass=config.mass)
        if props.volume <= 0:
            raise ConfigError(config.source, "patches",
                              "the surface encloses a negative volume: patches must be oriented with "
                              "(d/du x d/dv) pointing outward")
        self.props: MassProperties = props
        com = props.centre
        ctrl = points - com

        K = len(config.groups)
        group_of_point = _group_of_point(config, index, len(points))
        axes = np.asarray([g.axis for g in config.groups], dtype=np.float64)  # [K, 3]

        rest, basis = _deformation_basis(tess, ctrl, group_of_point, axes)
        corners = tess.corners

        extent = nodes.max(axis=0) - nodes.min(axis=0)
        self.mass = float(config.mass)
        self.body_length = float(extent.max())
        self.n_groups = K
        self.n_elements = len(corners)
        self.n_points = len(points)
        t = dict(dtype=dtype, device=self.device)
        self.com_rest = torch.tensor(com, **t)
        self.axis = torch.tensor(np.asarray(config.axis), **t)
        self.inertia = torch.tensor(props.inertia, **t)
        self.inertia_inv = torch.tensor(np.linalg.inv(props.inertia), **t)
        self.ctrl_rest = torch.tensor(ctrl, **t)
        self.group_of_point = torch.tensor(group_of_point, device=self.device)
        self.group_axes = torch.tensor(axes, **t)
        # component-major (c * E + e) so a matmul's output views as [B, 9, E] planes
        self.geom_rest = torch.tensor(rest.T.reshape(-1), **t)  # [9*E]
        self.geom_basis = torch.tensor(basis.transpose(0, 2, 1).reshape(2 * K, -1), **t)  # [2K, 9*E]
        self.centre_basis = torch.tensor(basis[..., :3].transpose(0, 2, 1).reshape(2 * K, -1), **t)  # [2K, 3*E]
        self.grid_weights = torch.tensor(tess.grid, **t)  # [G, P]
        drag, lift = coefficient_tables(config)
        self.drag_table, self.lift_table = torch.tensor(drag, **t), torch.tensor(lift, **t)

    def to(self, dtype=None, device=None) -> "AgentModel":
        return AgentModel(self.config, resolution=self.resolution,
                          dtype=dtype or self.dtype, device=device or self.device)

    def angular_velocity(self, R: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
        """The angular velocity ``w = I0^-1 R^T L`` in body axes (eq. 5; I0 symmetric, so a row
        vector times ``I0^-1``). ``R: [B, 3, 3]`` body to world, ``L: [B, 3]`` the angular momentum,
        world -> ``[B, 3]``; ``R @ w`` is the world's."""
        return (R.transpose(1, 2) @ L[..., None])[..., 0] @ self.inertia_inv

    def control_points(self, phi: torch.Tensor) -> torch.Tensor:
        """Deformed control points, body frame. ``phi: [..., K]`` -> ``[..., P, 3]`` (Rodrigues)."""
        K = self.n_groups
        pad = torch.cat([phi, torch.zeros_like(phi[..., :1])], dim=-1)  # index K -> angle 0
        gi = torch.where(self.group_of_point < 0, K, self.group_of_point)
        ang = pad[..., gi]  # [..., P]
        axes = torch.cat([self.group_axes, torch.zeros_like(self.group_axes[:1])], 0)[gi]  # [P, 3]
        r = self.ctrl_rest
        c, s = torch.cos(ang)[..., None], torch.sin(ang)[..., None]
        along = axes * (r * axes).sum(-1, keepdim=True)
        return along + (r - along) * c + torch.cross(axes.expand_as(r), r, dim=-1) * s

    def surface(self, phi: torch.Tensor) -> torch.Tensor:
        """Grid nodes of the deformed surface, body frame. ``phi: [..., K]`` -> ``[..., G, 3]``."""
        return self.grid_weights @ self.control_points(phi)

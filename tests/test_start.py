"""A scene's start section: the agent off the path, moving, rolled and spinning; bad start and
optimizer sections as one line."""
from __future__ import annotations

import math

import pytest
import torch

from torchagent import quaternion as quat
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.scene import build_world

from .conftest import SCENES


def test_a_start_section_puts_the_agent_off_the_path_and_moving():
    scene = load_scene(SCENES / "straight.yaml", ["start.position=[0, 0.2, 0]", "start.heading=[1, 1, 0]",
                                                  "start.velocity=[0.01, 0, 0]"])
    st = build_world(scene, dtype="float64").start(1)
    assert torch.allclose(st.x, torch.tensor([[0.0, 0.2, 0.0]], dtype=torch.float64))
    axis = quat.rotate(st.q, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))
    assert torch.allclose(axis, torch.tensor([[1.0, 1.0, 0.0]], dtype=torch.float64) / math.sqrt(2))
    assert torch.allclose(st.P, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))  # 100 kg x 0.01 m/s


def test_a_start_section_rolls_about_the_axis_and_spins():
    args = ["start.heading=[0, 1, 0]", "start.spin=[0.05, 0, -0.2]"]
    plain = build_world(load_scene(SCENES / "straight.yaml", args), dtype="float64").start(1)
    rolled = build_world(load_scene(SCENES / "straight.yaml", args + ["start.roll=90"]), dtype="float64")
    st = rolled.start(1)
    h = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    ex = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(quat.rotate(st.q, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)), h)  # axis kept
    # +90 degrees about the heading, right-handed: the body x axis goes to h x (its unrolled image)
    assert torch.allclose(quat.rotate(st.q, ex), torch.cross(h, quat.rotate(plain.q, ex), dim=-1), atol=1e-12)
    m = rolled.model
    R = quat.to_matrix(st.q)
    omega = (R @ (m.inertia_inv @ (R.transpose(1, 2) @ st.L[..., None])))[..., 0]  # eq. (5)
    assert torch.allclose(omega, torch.tensor([[0.05, 0.0, -0.2]], dtype=torch.float64))


@pytest.mark.parametrize("setting,message", [
    ("start.heading=[0, 0, 0]", "start.heading: must be a non-zero vector"),
    ("start.velocity=[1, 2]", "start.velocity: must be a 3 list of numbers"),
    ("start.spin=[0, 1]", "start.spin: must be a 3 list of numbers"),
    ("start.roll=400", "start.roll: must be <= 360"),
    ("start.omega=[0, 0, 1]", "start.omega: unknown key"),
    ("start={orientation: [1, 0, 0, 0.5]}", "start.orientation: must be a unit quaternion"),
    ("start={orientation: [1, 0, 0, 0], heading: [1, 0, 0]}", "start.orientation: sets what start.heading sets"),
    ("start={momentum: [0, 0, 0], velocity: [0, 0, 0]}", "start.momentum: sets what start.velocity sets"),
    ("start={angular_momentum: [0, 0]}", "start.angular_momentum: must be a 3 list of numbers"),
    ("optimizer.families=3", "optimizer.families: belongs to a method's own section now: optimizer.mgg.families"),
    ("optimizer.cmaes.sigma0=0", "optimizer.cmaes.sigma0: must be > 0"),
    ("optimizer.cmaes.crossover_rate=0.5", "optimizer.cmaes.crossover_rate: unknown key"),
])
def test_bad_start_and_optimizer_sections_fail_with_one_line(tmp_path, capsys, setting, message):
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(tmp_path / "r.npz"), "--set", setting])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1

"""``render_mode="rgb_array"``: the recorded envs' episodes as run files so far, drawn off screen
by the viewer's stage (:mod:`torchagent.viz`, the ``viz`` extra), one frame per call: the agent
at its latest sample, its trail, the path."""
from __future__ import annotations

import numpy as np
import torch

from torchagent.runfile import Run
from torchagent.runlog import GrowingRun
from torchagent.scene import World


class Recorder:
    """The episodes of the envs ``rows`` of ``env``, each a :class:`GrowingRun` of its truth."""

    def __init__(self, env, rows: list[int], size: tuple[int, int]):
        self.env, self.rows, self.size = env, rows, (int(size[0]), int(size[1]))
        self.runs: dict[int, GrowingRun] = {}
        self.shown: dict[int, tuple] = {}  # env -> (plotter, stage, run it shows)

    def start(self, rows: np.ndarray) -> None:
        env = self.env
        for b in set(rows.tolist()) & set(self.rows):
            truth = World(env.scenes[b], env.true_model, env.water, env.current, env.sim)  # what is simulated
            self.runs[b] = GrowingRun(truth, env.step_fn.build)
            self._drop(b)

    def append(self, rows: np.ndarray, traj, strokes: torch.Tensor, penalty: np.ndarray, t0: np.ndarray) -> None:
        """The cycle just swum by ``rows`` (``traj`` recorded, batch rows in ``rows``' order)."""
        for j, b in enumerate(rows.tolist()):
            if b in self.runs:
                part = {k: getattr(traj, k)[j].detach() for k in ("x", "q", "P", "L", "phi", "current")}
                self.runs[b].append(part | {"time": traj.time + float(t0[j])},
                                    strokes[j].detach().cpu().double().numpy(), float(penalty[j]), {})

    def frames(self) -> list[np.ndarray]:
        return [self._frame(b) for b in self.rows]

    def _frame(self, b: int) -> np.ndarray:
        from torchagent.viz.backend import check_offscreen, require_pyvista
        from torchagent.viz.frames import Playback
        from torchagent.viz.stage import Stage

        run = self.runs[b]
        if not run.cycles:  # nothing swum yet: the start alone
            return self._start_frame(b)
        fields = Run(run.fields(copy=False))
        fields.source = run.world.scene.source
        if b not in self.shown:
            pv = require_pyvista()
            check_offscreen()
            pl = pv.Plotter(off_screen=True, window_size=list(self.size))
            pl.set_background("white")
            stage = Stage(pv, pl, Playback(fields, resolution=6))
            stage.fit_camera()
            self.shown[b] = (pl, stage)
        pl, stage = self.shown[b]
        stage.pb.extend(fields)
        stage.update(stage.pb.n_frames - 1)
        pl.render()
        return np.asarray(pl.screenshot(return_img=True))[..., :3].copy()

    def _start_frame(self, b: int) -> np.ndarray:
        """Before the first cycle: the start, held for two samples, as a still (not kept)."""
        env = self.env
        st = env.state[b:b + 1]
        opts = dict(dtype=env.model.dtype, device=env.model.device)
        held = {k: torch.cat([t, t]) for k, t in zip("xqPL", st.astuple())}
        self.runs[b].append(held | {"phi": torch.zeros(2, env.K, **opts), "current": torch.zeros(2, 3, **opts),
                                    "time": torch.zeros(2, **opts)}, np.zeros((env.K, 2)), 0.0, {})
        frame = self._frame(b)
        self.start(np.array([b]))  # the episode's run begins empty again
        return frame

    def _drop(self, b: int) -> None:
        shown = self.shown.pop(b, None)
        if shown is not None:
            shown[0].close()

    def close(self) -> None:
        for b in list(self.shown):
            self._drop(b)

"""Why a case is lost: the adaptive controller whose escalated search starts from the truth.

    python tools/diagnose_lost.py CASES [NAME ...] -o DIR [--from-belief] [--library LIB] [--set KEY=VALUE ...]

Swims the named cases of a cases file (all of them where none is named) with the default
adaptive controller, one case at a time, with one change: where the controller escalates (its
coverage signals, read from its belief as always, ask for a search), the warm-started CMA-ES
scores its candidates from the **true** state, in the **true** water (current, density) with the
**true** body (drag and lift tables), with no force scale or lift factor of the belief's on top.
The choice it starts from (the verified library choice) and the decision to escalate stay the
belief's. Against the plain adaptive controller on the same case this tells a poor belief (the
truth's search holds the case) from a poor one-cycle choice (it does not, with the truth).
Writes ``DIR/table.md``, ``DIR/table.json`` and ``DIR/runs/`` as ``torchagent evaluate`` does,
the method named ``adaptive+truth-search``. ``--from-belief`` is the control: the same hook and
step, scoring from the belief as the controller does (method ``adaptive+hook``); where it differs
from ``torchagent evaluate --methods adaptive``, the step's rounding alone moves the case.

What the hook relies on in ``controllers/adaptive.py`` (not edited here):
``AdaptiveController._escalate(obs, believed, ...)`` scores its search only through
``self._evaluator(sub, water, force_scale)``, where ``sub.rows`` are the scenes' indices in the
swim; and, in the default settings (``robust`` > 0, ``refine`` 0), ``_evaluator`` is called from
nowhere else while ``_escalate`` runs. And in ``controllers/swim.py``: at ``choose`` time the
swim's ``state``, ``u_prog``, ``current``, ``path``, ``windows``, ``model``, ``water`` and
``sim`` are the true ones at the cycle's start (``Swim.cycle`` makes the ``Observation`` before
it advances them).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import torch

from controllers.adaptive import POPULATION, AdaptiveConfig, AdaptiveController
from controllers.context import body_spin
from controllers.cycle import cycle_problem
from controllers.evaluate import case_scene, load_cases, row, write_tables
from controllers.library import load_library
from controllers.search import cycle_evaluator
from controllers.swim import Swim
from torchagent.config import ConfigError
from torchagent.path import CubicPath
from torchagent.rollout import Current, step_for
from torchagent.runfile import save_run
from torchagent.scene import build_world
from torchagent.shipped import resolve

LIBRARY = ROOT / "controllers" / "libraries" / "jellyfish.npz"
METHOD, CONTROL = "adaptive+truth-search", "adaptive+hook"


class TruthSearch(AdaptiveController):
    """The adaptive controller whose escalated search scores candidates in the truth of
    :attr:`swim` (set before the first cycle); everything else is the controller's own."""

    swim: Swim
    _searching = False
    _true_step = None
    from_truth = True  # False: the control, the belief's own search through the same hook and step

    def _escalate(self, obs, believed, *rest):
        self._searching = True
        try:
            return super()._escalate(obs, believed, *rest)
        finally:
            self._searching = False

    def _evaluator(self, obs, water, force_scale):
        if not self._searching:
            return super()._evaluator(obs, water, force_scale)
        s = self.swim
        if self._true_step is None:  # the true body in the true water, made once
            self._true_step = step_for(s.model, s.water, s.sim, s.worlds[0].scene.sim.backend, POPULATION)
        if not self.from_truth:  # the control: the belief's search, through this hook and its step
            return cycle_evaluator(self.model, self.water, self.sim, obs.problem, obs.state, Current.constant(water),
                                   t0=obs.t0, step_fn=self._true_step, weights=self.planner.weights,
                                   band=self.planner.return_band * self.model.body_length,
                                   end_cost=self._spin_cost if self.cfg.spin_weight else None,
                                   force_scale=force_scale)
        idx = torch.tensor(obs.rows, device=s.model.device)
        state = s.state[idx]  # the true state at this cycle's start
        problem = cycle_problem(CubicPath(s.path.ctrl[idx]), state, s.u_prog[idx], s.windows[idx])

        def spin(final):  # the controller's spin cost, of the true body
            return self.cfg.spin_weight * (body_spin(s.model, final, cycle_time=self.cycle_time) ** 2).sum(-1)

        return cycle_evaluator(s.model, s.water, s.sim, problem, state, s.current.select(idx), t0=obs.t0,
                               step_fn=self._true_step, weights=self.planner.weights,
                               band=self.planner.return_band * s.model.body_length,
                               end_cost=spin if self.cfg.spin_weight else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", help="cases file or a shipped one's name")
    ap.add_argument("names", nargs="*", help="the cases to swim (default: all)")
    ap.add_argument("-o", "--output", required=True, help="output folder")
    ap.add_argument("--library", default=str(LIBRARY), help="library file (default: the shipped jellyfish.npz)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scene setting for every case (e.g. planner.max_cycles=40)")
    ap.add_argument("--from-belief", action="store_true",
                    help="the control: the escalated search from the belief, as the controller's own, "
                         "through this tool's hook and step (method adaptive+hook)")
    args = ap.parse_args()
    try:
        cases = load_cases(resolve(args.cases, "cases"), args.set)
        known = {c.name for c in cases.cases}
        if missing := [n for n in args.names if n not in known]:
            raise ConfigError(cases.source, "cases", f"no case named {', '.join(missing)}")
        chosen = [c for c in cases.cases if not args.names or c.name in args.names]
        library, out = load_library(args.library), Path(args.output)
        (out / "runs").mkdir(parents=True, exist_ok=True)
        rows = []
        for case in chosen:
            world = build_world(case_scene(cases, case))
            controller = TruthSearch([world], library, config=AdaptiveConfig())
            controller.from_truth = not args.from_belief
            loop = controller.swim = Swim([world], controller)
            while loop.n_cycles < loop.max_cycles and loop.cycle():
                pass
            run = loop.result().runs[0]
            method = CONTROL if args.from_belief else METHOD
            save_run(out / "runs" / f"{case.name}_{method.replace('+', '_').replace('-', '_')}.npz", run)
            rows.append(row(case, method, run))
            r = rows[-1]
            print(f"{case.name:24s} {'reached' if r['reached'] else 'NOT reached':12s} mean "
                  f"{r['mean_distance_bl']:.3f} max {r['max_distance_bl']:.3f} BL, "
                  f"{r['rollouts_per_cycle']:.0f} rollouts a cycle, {100 * r['escalated_share']:.0f}% escalated",
                  flush=True)
        write_tables(rows, out, cases, library)
    except ConfigError as err:  # one line and exit 2, as torchagent's commands
        ap.exit(2, f"{ap.prog}: error: {err}\n")


if __name__ == "__main__":
    main()

"""What chooses the strokes: the penalty, the optimisers (MGG real-coded GA, CMA-ES) behind one
ask/tell interface, and the cycle planner. See README.md."""
from .base import Optimizer, minimize
from .cmaes import CMAES
from .ga import MGG, blx_alpha, uniform_mutation
from .penalty import cycle_penalty
from .planner import OPTIMIZERS, PlanResult, plan

__all__ = ["CMAES", "MGG", "OPTIMIZERS", "Optimizer", "PlanResult", "blx_alpha", "cycle_penalty", "minimize",
           "plan", "uniform_mutation"]

"""What chooses the strokes: the penalty, the optimisers (MGG real-coded GA, CMA-ES) behind one
ask/tell interface, the swim loop and its controllers (search, replay), and the controller
library. See README.md and docs/."""
from .base import Optimizer, Streams, minimize
from .cmaes import CMAES
from .ga import MGG, blx_alpha, uniform_mutation
from .penalty import cycle_penalty
from .planner import PlanResult, plan
from .replay import ReplayController
from .search import OPTIMIZERS, SearchController
from .swim import Choice, Controller, Observation, SwimResult, swim

__all__ = ["CMAES", "Choice", "Controller", "MGG", "OPTIMIZERS", "Observation", "Optimizer", "PlanResult",
           "ReplayController", "SearchController", "Streams", "SwimResult", "blx_alpha", "cycle_penalty",
           "minimize", "plan", "swim", "uniform_mutation"]

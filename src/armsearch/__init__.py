"""armsearch: POMDP planning of the search for a known object by an eye-in-hand robotic arm.

The front door (:mod:`armsearch.api`), after POMDPs.jl's ``solve`` / ``simulate``::

    search = armsearch.load("seed-box")
    run = armsearch.simulate(search, armsearch.planner("greedy", search), seed=7)
"""

from armsearch.api import Evaluation, SearchRun, evaluate, load, planner, simulate, solve

__version__ = "0.1.0"

__all__ = ["Evaluation", "SearchRun", "__version__", "evaluate", "load", "planner", "simulate", "solve"]

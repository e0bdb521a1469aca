"""A Gymnasium environment of the search (the optional ``gym`` extra: ``pip install armsearch[gym]``).

``import armsearch.gym`` registers ``armsearch/Search-v0``::

    import gymnasium
    import armsearch.gym  # noqa: F401 (registers the environment)

    env = gymnasium.make("armsearch/Search-v0", scenario="seed-box")   # or a TOML path, or a SearchModel
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

One episode is one search in the model world of :class:`armsearch.evaluation.episode.ModelSensor`: the
truth is drawn from the prior in :meth:`SearchEnv.reset` (or given as ``options={"truth": h}``), each
action is a snapshot at a viewpoint, the observation is sampled from P(O | truth, viewpoint) and the
truth drifts with the scenario's motion between pictures, and the belief is predicted and corrected
exactly as :func:`~armsearch.evaluation.episode.run_episode` does. The robot clock charges each decision
the scenario's fixed ``decision_s`` (none when it is measured: the agent's thinking is not timed).

* observation: ``{"belief": Box([0, 1], (H,), float64), "pose": Discrete(V + 1)}``, the distribution over
  the hypotheses and the camera pose (0 = home, ``1 + v`` = viewpoint ``v``);
* action: ``Discrete(V)``, the viewpoint of the next snapshot;
* reward: minus the step's cost, ``-SearchModel.action_costs(pose)[viewpoint]`` (snapshot, motion and
  time costs as the planners price them);
* terminated: the scenario's stop rule (:func:`armsearch.search.stopping.rule_stop`) ends the search;
  truncated: the snapshot budget (``max_snapshots``, default the scenario's ``stop.max_snapshots``);
* info: ``truth`` (the true hypothesis now), ``observation`` (0 = O1 seen, 1 = O2 not seen), ``cost``,
  ``picture_s``; at the end ``declared``, ``declared_probability``, ``stopped_by``, ``correct``, ``success``
  (as in :class:`~armsearch.evaluation.episode.Episode`: a moving object's block must also be met by the push)
  and ``success_probability``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces

from armsearch.api import load
from armsearch.errors import ConfigurationError
from armsearch.evaluation.episode import ModelSensor, StopReason, conclude, sample_truth, snapshot_budget
from armsearch.search.stopping import Declaration, best_declaration, rule_stop, truth_json
from armsearch.search.structured import HOME, SearchModel

ENV_ID = "armsearch/Search-v0"

Observation = dict[str, Any]


class SearchEnv(gymnasium.Env[Observation, np.int64]):
    """One search of a scenario as a Gymnasium episode (see the module docstring).

    ``SearchEnv(scenario="seed-box" | path | SearchModel, max_snapshots=None, render_mode=None | "ansi")``.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012 (Gymnasium's class attribute)

    def __init__(self, scenario: str | Path | SearchModel = "seed-box", max_snapshots: int | None = None,
                 render_mode: str | None = None) -> None:
        self.search = load(scenario)
        self.max_snapshots = snapshot_budget(self.search, max_snapshots)
        if self.max_snapshots < 1:
            raise ConfigurationError(f"max_snapshots must be at least 1, got {self.max_snapshots}; give "
                                     "max_snapshots >= 1 or None (the scenario's stop.max_snapshots)")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        n_h, n_v = self.search.n_hypotheses, self.search.n_viewpoints
        self.observation_space = spaces.Dict({
            "belief": spaces.Box(0.0, 1.0, shape=(n_h,), dtype=np.float64),
            "pose": spaces.Discrete(n_v + 1),
        })
        self.action_space = spaces.Discrete(n_v)
        self.belief = self.search.prior.copy()
        self.pose = HOME
        self.truth = -1
        self.snapshots = 0
        self._sensor: ModelSensor | None = None
        self._clock = self._picture_s = 0.0
        self._done = True

    # ------------------------------------------------------------------ Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Observation, dict[str, Any]]:
        """Start a search: the prior belief, the camera at home, a truth drawn from the prior with
        ``self.np_random`` (or ``options["truth"]``, a hypothesis index)."""
        super().reset(seed=seed)
        search = self.search
        if options is not None and options.get("truth") is not None:
            truth = int(options["truth"])
            if not 0 <= truth < search.n_hypotheses:
                raise ValueError(f"options['truth'] must be a hypothesis index in 0..{search.n_hypotheses - 1}")
        else:
            truth = sample_truth(search, self.np_random)
        self._sensor = ModelSensor(search, truth, self.np_random)
        self.belief, self.pose, self.truth, self.snapshots = search.prior.copy(), HOME, truth, 0
        self._clock = self._picture_s = 0.0
        self._done = False
        return self._observation(), {"truth": truth}

    def step(self, action: int | np.integer) -> tuple[Observation, SupportsFloat, bool, bool, dict[str, Any]]:
        """Take the snapshot at viewpoint ``action``: observe, predict and update the belief, check the stop rule."""
        if self._done or self._sensor is None:
            raise RuntimeError("the search has ended (or not started): call reset()")
        if not self.action_space.contains(np.int64(action)) or int(action) != action:
            raise ValueError(f"action must be a viewpoint index in 0..{self.search.n_viewpoints - 1}, got {action!r}")
        search, viewpoint = self.search, int(action)
        cost = float(search.action_costs(self.pose)[viewpoint])
        self._clock += search.timing.decision_charge(0.0)
        reading = self._sensor.observe(viewpoint, self._clock)
        interval = reading.picture_s - self._picture_s
        self.belief = search.update(search.predict(self.belief, interval), viewpoint, reading.observation)
        self._picture_s, self._clock = reading.picture_s, max(self._clock, reading.done_s)
        self.pose, self.snapshots = viewpoint, self.snapshots + 1
        self.truth = int(self._sensor.truth)
        info: dict[str, Any] = {"truth": self.truth, "observation": int(reading.observation), "cost": cost,
                                "picture_s": float(reading.picture_s)}
        declaration = rule_stop(search, self.belief, viewpoint, reading.observation)
        terminated = declaration is not None
        truncated = not terminated and self.snapshots >= self.max_snapshots
        if terminated or truncated:
            info.update(self._finish(declaration, "rule" if terminated else "budget"))
        return self._observation(), -cost, terminated, truncated, info

    def render(self) -> str | None:
        """``"ansi"``: the map of P(block covered) in percent, P(absent) (and P(gone)), the pose and the step."""
        if self.render_mode != "ansi":
            return None
        search = self.search
        marginals = (search.hypothesis_blocks.T @ self.belief).reshape(search.lattice.rows, search.lattice.cols)
        rows = "\n".join(" ".join(f"{p:3.0f}" for p in row) for row in 100 * marginals)
        where = "home" if self.pose == HOME else search.viewpoint_names[self.pose]
        ends = f"absent {100 * self.belief[search.absent_index]:.1f}%"
        if search.gone_index is not None:
            ends += f", gone {100 * self.belief[search.gone_index]:.1f}%"
        return f"{search.name}: snapshot {self.snapshots}, camera at {where}, {ends}\n{rows}\n"

    # ------------------------------------------------------------------ internals
    def _observation(self) -> Observation:
        return {"belief": np.clip(self.belief, 0.0, 1.0), "pose": np.int64(self.pose + 1)}

    def _finish(self, declaration: Declaration | None, stopped_by: StopReason) -> dict[str, Any]:
        """End the search as :func:`~armsearch.evaluation.episode.run_episode` does: declare, push, judge."""
        search, sensor = self.search, self._sensor
        assert sensor is not None
        self._done = True
        if declaration is None:
            declaration = best_declaration(search, self.belief)
        ending = conclude(search, sensor, self.belief, declaration, stopped_by, self.pose, self._picture_s,
                          self._clock, int(sensor.truth))
        self._clock = ending.robot_seconds
        return {"declared": declaration.as_json(), "declared_probability": float(declaration.probability),
                "stopped_by": stopped_by, "correct": ending.correct, "success": ending.success,
                "success_probability": ending.success_probability,
                "judged_truth": truth_json(search, ending.judged_truth), "final_truth": ending.final_truth,
                "intercepted": ending.intercepted}

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="armsearch.gym:SearchEnv")

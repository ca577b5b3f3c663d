"""The referee's mapping score: a robot's map against the noise-free field on the map's grid."""

from __future__ import annotations

import numpy as np

from scenarios.fields import GaussianMixtureField
from scenarios.loader import load_scenario
from scenarios.simulator import Simulator
from transport.messages import KnowledgeReply


def _reply(mean: np.ndarray) -> KnowledgeReply:
    return KnowledgeReply(run="r", sender=0, seq=0, t=0.0, mean=mean, n_obs=1, decisions=1)


def test_mapping_rmse_scores_every_map_against_the_field_on_its_own_grid() -> None:
    scenario = load_scenario("case4")
    sim = Simulator(scenario, "r", bus=None, participant=None)  # scoring needs no transport
    field = GaussianMixtureField.from_scenario(scenario)
    rng = np.random.default_rng(0)
    # two maps of one shape (the second is scored against the grid computed for the first),
    # then other shapes, then the first shape again
    for ny, nx in ((40, 40), (40, 40), (25, 60), (60, 25), (40, 40)):
        mean = rng.normal(size=(ny, nx))
        truth = field.grid(nx, ny).values  # values[j, i] at (x[i], y[j])
        expected = float(np.sqrt(np.mean((mean - truth) ** 2)))
        assert sim.mapping_rmse(_reply(mean)) == expected
    # a perfect map scores 0 on every shape
    for ny, nx in ((40, 40), (25, 60)):
        assert sim.mapping_rmse(_reply(field.grid(nx, ny).values)) == 0.0

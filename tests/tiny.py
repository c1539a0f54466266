"""The smallest training configs, shared by the tests that train (test_train, test_checkpoint,
test_distributed, test_export) and by conftest's `runs` fixture; a scored evaluation row for the
report's and the seed summaries' tests."""

import numpy as np

from jaxform import config

# The smallest config that trains end to end (tests/test_distributed.py passes it to the CLI as --set).
TINY = {"env": {"max_steps": 30}, "filter": {"iterations": 2},
        "agent": {"batch_size": 8, "actor_hidden": [32, 32], "critic_hidden": 16, "critic_mlp": [32, 32]},
        "train": {"envs": 4, "iterations": 4, "segment": 2, "warmup": 8, "buffer_size": 64, "eval_episodes": 4,
                  "eval_steps": 20}}


def tiny_sections(**train_kw):
    return config.load_dict({**TINY, "train": {**TINY["train"], **train_kw}})


def stage_two(init_from, seeds=2):
    """A stage 2 (2 cylinders) from run init_from; no update happens (the warm-up outlasts the run)."""
    return config.load_dict({"env": {"max_steps": 30, "n_static_min": 2, "n_static_max": 2},
                             "filter": {"iterations": 2},
                             "agent": {"batch_size": 8, "actor_hidden": [32, 32], "critic_hidden": 16,
                                       "critic_mlp": [32, 32]},
                             "train": {"seeds": seeds, "envs": 4, "iterations": 2, "segment": 2, "warmup": 10_000,
                                       "buffer_size": 64, "init_from": str(init_from)}})


def four_scored_episodes() -> dict:
    """One goal-protocol row from four episodes: 2 successes, 1 collision (an obstacle and a robot), 1
    stuck timeout."""
    from jaxform import env, episodes, protocols

    case = protocols.cases("goal", env.EnvParams(), 4)[0]
    rec = {"outcome": np.array([1, 1, 2, 3]), "length": np.array([100, 300, 50, 500]), "goals": np.zeros(4, int),
           "target_timeouts": np.zeros(4, int), "stuck": np.array([False, False, False, True]),
           "hit": np.array([0, 0, 6, 0]),  # the collision touched an obstacle and a robot
           "passive": np.array([False, False, False, False]),  # and a robot that moved
           "formation_error": np.array([0.2, 0.4, 1.0, 0.6]), "final_formation_error": np.array([0.1, 0.3, 0.8, 0.4]),
           "interventions": np.zeros(4),
           "min_clearance": np.array([0.3, 0.2, 0.1, 0.5]), "return": np.array([1.0, 2.0, -3.0, 4.0])}
    return episodes.summarise(case, rec)



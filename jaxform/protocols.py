"""The paper's evaluation protocols (section V-B) as lists of cases: a scenario and a number of episodes.

  goal            single-goal reaching, empty arena (paper table sims; 1,000 trials)
  goal_obstacles  single-goal reaching among 3 random cylinders (table sims; 1,000 trials)
  spath           8 S-shaped paths x 15 start configurations = 120 tests, 200 steps per target
  configs         the five start configurations (table configs), empty arena
  configs_obstacles  the five start configurations among 3 cylinders (table config_obst)
  more_obstacles  4-8 static obstacles mixing cylinders, boxes and wall sections; 3 and 4 dynamic
  generalisation  3-8 robots, 100 episodes each (table gener)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from . import env
from .env.params import STARTS

PROTOCOLS = ("goal", "goal_obstacles", "spath", "configs", "configs_obstacles", "more_obstacles", "generalisation")
N_PATH_TESTS = 120  # 8 paths x 15 start configurations
GOAL_RADIUS = 0.2  # m: the paper's goal (../shared/spec.md), whatever radius a run trained with


@dataclass(frozen=True)
class Case:
    label: str
    params: env.EnvParams
    episodes: int
    steps: int
    path_tests: bool = False  # episode i runs path i // 15 from start configuration i % 15


def cases(protocol: str, base: env.EnvParams, episodes: Optional[int] = None, steps: int = 500,
          stuck_ends: bool = False) -> list:
    """The cases of a protocol, built from the run's env params (robot count, reward, geometry).
    stuck_ends: whether a stuck robot ends a single-goal test as it ends a training episode
    (`train.eval_stuck_ends`). The paper's tests end on the goal, a collision or the step limit
    (../shared/spec.md, test episode), and its robots "moved sequentially" in face-to-face: a robot
    waiting its turn for 3 s is stuck by the training rule. The S-path never ends on it."""
    single = base.replace(mode="single", max_steps=steps, start="random", goal_radius=GOAL_RADIUS, n_static_min=0,
                          n_static_max=0, n_dynamic_min=0, n_dynamic_max=0, static_kinds=("cylinder",),
                          stuck_ends=stuck_ends)
    cylinders = single.replace(n_static_min=3, n_static_max=3)  # stage 2's training scenario
    if protocol == "goal":
        return [Case("no obstacles", single, episodes or 1000, steps)]
    if protocol == "goal_obstacles":
        return [Case("with obstacles", cylinders, episodes or 1000, steps)]
    if protocol in ("configs", "configs_obstacles"):
        world = single if protocol == "configs" else cylinders
        return [Case(s, world.replace(start=s), episodes or 100, steps) for s in STARTS[1:]]
    if protocol == "more_obstacles":
        mixed = single.replace(static_kinds=("cylinder", "box", "wall"))
        out = [Case(f"{k} static", mixed.replace(n_static_min=k, n_static_max=k), episodes or 1000, steps)
               for k in range(4, 9)]
        return out + [Case(f"{k} dynamic", single.replace(n_dynamic_min=k, n_dynamic_max=k), episodes or 1000, steps)
                      for k in (3, 4)]
    if protocol == "generalisation":
        return [Case(f"{n} robots", single.replace(n_robots=n), episodes or 100, steps) for n in range(3, 9)]
    if protocol == "spath":
        per_target = 200
        # The paper's S-path test: a target not reached within 200 steps counts as a timeout and the
        # next one is given, so a stuck robot does not end the path (stuck_ends=False).
        path = single.replace(mode="path", path_len=6, target_steps=per_target, max_steps=6 * per_target + 1,
                              stuck_ends=False)
        return [Case("S-path", path, episodes or N_PATH_TESTS, 6 * per_target + 1, path_tests=True)]
    raise ValueError(f"--protocol: must be one of {PROTOCOLS}, got {protocol!r}")



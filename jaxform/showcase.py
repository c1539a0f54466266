"""What the README's main job shows after its short training: the run's training curves, and an episode
of the committed trained agent (pretrained/, with its provenance) as a GIF, with its recorded figures.

The 2-minute smoke training checks the pipeline; it does not learn the task (a few % single-goal success
is expected). The committed agent shows what the full pipeline gives.
"""

from __future__ import annotations

import os

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRETRAINED = os.path.join(REPO, "pretrained", "recipe")  # the recipe's three stages, seed 0 shown


def show(run_dir: str, seed: int = 0) -> list[str]:
    """RUN/curves.png and RUN/showcase/pretrained_goal_*.gif; returns their paths (none if pretrained/ is absent)."""
    from . import plot
    from .evaluate import policy_and_sections, render_episodes

    paths = [plot.plot([run_dir], os.path.join(run_dir, "curves.png"))]
    if os.path.isdir(PRETRAINED):
        act, sections, _ = policy_and_sections(PRETRAINED)  # its one saved iteration
        fp = sections["filter"].replace(mode="certified")
        paths += render_episodes(os.path.join(run_dir, "showcase"), act, "goal", sections["env"], fp, 1, seed,
                                 sections["train"].eval_steps, 1, stem="pretrained_goal",
                                 stuck_ends=sections["train"].eval_stuck_ends)
    return paths


def recorded() -> str:
    """The committed agent's recorded single-goal figures, one line."""
    from . import results

    row = results.read(os.path.join(PRETRAINED, "eval", "goal_certified"))["rows"][0]
    return (f"{row['success']:.1%} single-goal success, {row['collision']:.1%} collisions, final formation error "
            f"{row['final_formation_error_m']:.2f} m over {row['episodes']} trials (certified filter)")

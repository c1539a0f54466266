"""The learners: attention MASAC (ours; `critic: central` is the MASAC baseline) and MADDPG."""

from . import maddpg, masac


def algorithm(ac: masac.AgentConfig):
    """The learner module for an agent section: masac or maddpg."""
    return maddpg if ac.algorithm == "maddpg" else masac

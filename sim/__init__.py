"""Encounter simulator, Gymnasium environments, training and evaluation.

Importing ``sim`` registers the Gymnasium environments ``daa/HeadOn-v0``,
``daa/HeadOnCrossing-v0``, ``daa/Random-v0`` and ``daa/File-v0``.
"""

from sim.envs import register_envs

register_envs()

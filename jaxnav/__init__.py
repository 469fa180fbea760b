"""jaxnav: patch-based path planning with DDPG, the environment and the learner fused in one JAX program."""

__version__ = "0.1.0"

"""Simulated Tactile-AIRL tasks (installed as ``tactile_airl_envs``)."""

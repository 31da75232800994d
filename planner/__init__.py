"""Polynomial-shape obstacle avoidance for highly redundant arms."""

__version__ = "0.1.0"

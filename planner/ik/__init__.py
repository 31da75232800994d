"""Polynomial-shape inverse kinematics: the CasADi NLP and the reference method."""

from planner.ik.polynomial import PolynomialIK, initial_guess
from planner.ik.reference import ReferenceIK
from planner.ik.result import IKError, IKResult

__all__ = ["IKError", "IKResult", "PolynomialIK", "ReferenceIK", "initial_guess"]

"""Polynomial-shape inverse kinematics: the CasADi NLP and the reference method."""

from planner.ik.polynomial import PolynomialIK, initial_guess
from planner.ik.reference import ReferenceIK
from planner.ik.result import IKError, IKReason, IKResult

__all__ = ["IKError", "IKReason", "IKResult", "PolynomialIK", "ReferenceIK", "initial_guess"]

"""Robot models: the paper's N-link arm and standard arms from example-robot-data."""

from robots.arm import TRIPLET_DIRECTIONS, Arm, JointLimits, NotAPlanarChain, SensorTripletFrame, triplet_name
from robots.catalogue import available, load
from robots.layout import ALL_ROUND, ALL_ROUND_TIP, SWEEP, TIP_CAP, Coverage, coverage_layout
from robots.nlink import default_triplets, nlink_arm

__all__ = [
    "ALL_ROUND",
    "ALL_ROUND_TIP",
    "TIP_CAP",
    "SWEEP",
    "Arm",
    "JointLimits",
    "NotAPlanarChain",
    "SensorTripletFrame",
    "TRIPLET_DIRECTIONS",
    "available",
    "default_triplets",
    "load",
    "nlink_arm",
    "coverage_layout",
    "Coverage",
    "triplet_name",
]

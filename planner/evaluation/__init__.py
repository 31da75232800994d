"""The evaluation layer: the scorer (true clearance) and the trajectory metrics.
"""

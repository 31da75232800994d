"""The planning layer: settings, statuses and reasons, the rule set, the path planner, the controller.
"""

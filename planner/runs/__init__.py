"""Runs: closed loops, the offline run, the smoothing comparison, the paper reproduction, studies.
"""

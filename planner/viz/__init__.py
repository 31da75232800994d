"""Figures (matplotlib) and the 3D replay (meshcat).
"""

"""The model layer: kinematics, configuration polynomials, task paths, obstacles, known geometry,
trajectories and regions.
"""

"""The world layer: the truth (obstacles, moving obstacles, the floor), simulators, the board in the loop,
scenarios and random scenes.
"""

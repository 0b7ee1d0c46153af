"""The spacecraft's surroundings along its orbit: orbit sources, gravity, geomagnetic field,
atmosphere, Sun, and their values on the estimation grid.
"""

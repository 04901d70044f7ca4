"""mrmap's numeric core: the tiled multi-resolution map, RegisterScan, the matchers, metrics.

Pure functions over numpy arrays (hot loops in numba). Imports protocol only: never zenoh,
pymunk, sim2d, center or robot_agent.
"""

"""mrmap: distributed multi-robot 2D mapping over Eclipse Zenoh.

The folders beside this file are its subpackages: protocol <- mapping <- center, robot_agent
<- deploy (sim2d imports protocol only).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("mrmap")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

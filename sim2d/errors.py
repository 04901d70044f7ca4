"""The exception tree of sim2d: one subclass of MrmapError per concern."""

from mrmap.protocol.errors import MrmapError


class SimError(MrmapError):
    """Base of sim2d's errors."""


class WorldError(SimError):
    """A world file or world description is malformed or unusable; names the file and line."""


class RouteError(SimError):
    """No start pose or no collision-free route could be found in a world."""

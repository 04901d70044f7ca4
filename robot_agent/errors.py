"""Errors of the robot agent."""

from mrmap.protocol.errors import MrmapError


class AgentError(MrmapError):
    """Bad agent configuration or a sensor source that cannot start."""

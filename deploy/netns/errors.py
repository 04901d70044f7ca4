"""Errors of the network-namespace deployment."""

from mrmap.protocol.errors import MrmapError


class NetnsError(MrmapError):
    """A namespace, link, fault or managed process could not be set up; names the command."""

"""Errors of the mapping core."""

from mrmap.protocol.errors import MrmapError


class MappingError(MrmapError):
    """Bad input to a mapping-core function (wrong shapes, non-finite poses, bad config)."""

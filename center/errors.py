"""Errors of the center."""

from mrmap.protocol.errors import MrmapError


class CenterError(MrmapError):
    """Bad center configuration (the text names the file and field) or a fatal server fault."""

"""Errors of the center."""

from protocol.errors import MrmapError


class CenterError(MrmapError):
    """Bad center configuration (the text names the file and field) or a fatal server fault."""

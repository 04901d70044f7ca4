from mrmap.protocol.errors import MrmapError


class ViewerError(MrmapError):
    """The viewer cannot serve or record (an address taken, a file not writable)."""

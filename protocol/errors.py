"""The exception tree of mrmap's protocol layer."""


class MrmapError(Exception):
    """Base of every error mrmap raises on purpose."""


class ProtocolError(MrmapError):
    """A message, key or file violates the protocol; the text names the field and the problem."""


class DecodeError(ProtocolError):
    """Bytes received could not be decoded into a valid message.

    This is the one exception `protocol.codec.decode` raises for bad input, whatever is
    wrong with it (truncated, wrong types, NaN, oversize, unknown schema version...).
    """


class KeyError_(ProtocolError):
    """A key expression or id that would be unsafe or is not part of mrmap's key space."""


class FormatError(ProtocolError):
    """A file (map_server YAML/PGM, TUM, CARMEN log) is malformed; names the file and line."""

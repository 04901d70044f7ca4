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


class KeyExprError(ProtocolError):
    """A key expression or id that would be unsafe or is not part of mrmap's key space."""


KeyError_ = KeyExprError  # the earlier name, kept for code written against it


class FormatError(ProtocolError):
    """A file (map_server YAML/PGM, TUM, CARMEN log) is malformed; names the file and line."""


class EndpointConfigError(ProtocolError):
    """Bad Zenoh endpoint arguments or config file (protocol.endpoints)."""


class EncodeError(ProtocolError):
    """A message could not be encoded (not a protocol message, or a field of the wrong type)."""

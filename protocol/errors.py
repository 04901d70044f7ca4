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


SHOWN_CHARS = 80  # the most of one value an error text shows


def shown(value, limit: int = SHOWN_CHARS) -> str:
    """repr(value) cut to `limit` characters (with how long it was), for error texts: a
    megabyte-long field must not become a megabyte-long log line. Floats in %g form."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict) and len(value) > limit:
        return f"<dict of {len(value)}>"
    if isinstance(value, str | bytes | bytearray | list | tuple) and len(value) > 4 * limit:
        text = repr(value[: 4 * limit])  # no repr of the whole: it may be megabytes
    else:
        text = repr(value)
    if len(text) <= limit:
        return text
    size = len(value) if hasattr(value, "__len__") else len(text)
    return f"{text[: limit - 3]}... ({type(value).__name__} of {size})"

"""A message's bytes with one field changed or removed, for decoder tests."""

import msgpack


def patched_bytes(data: bytes, path: list, value) -> bytes:
    """data (a msgpack map) with the field at path (keys, outermost first) set to value,
    or removed when value is KeyError."""
    body = msgpack.unpackb(data)
    d = body
    for k in path[:-1]:
        d = d[k]
    if value is KeyError:
        del d[path[-1]]
    else:
        d[path[-1]] = value
    return msgpack.packb(body, use_bin_type=True)

"""mrmap's wire protocol: messages, their codec, key expressions, tile geometry and file formats.

Depends on nothing else of mrmap (numpy and msgpack only).
"""

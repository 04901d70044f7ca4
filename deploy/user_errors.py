"""What a user reads when a command fails on their input: one line `mrmap <command>: <what is
wrong, what to do>` instead of a traceback (`mrmap -v ...` shows the traceback too).

Errors raised on purpose (`MrmapError` and its subclasses), Zenoh's `ZError` (bad endpoints,
a port in use, no router to connect to) and file errors (`OSError`) are user errors; anything
else is a bug and keeps its traceback.
"""

from __future__ import annotations

import re

from mrmap.protocol.errors import MrmapError


class UsageError(MrmapError):
    """Arguments that do not fit together (the text says which and what to give instead)."""


# Zenoh's messages end with the Rust source location: " at /root/.cargo/.../lib.rs:62."
_RUST_LOCATION = re.compile(r"\s+at\s+/\S+\.rs:\d+\.?\]?")

# (substring of Zenoh's message, what to do) for the failures a user actually hits
_ZENOH_HINTS = (
    ("Address already in use",
     "another process listens there (a running mrmap center or router, zenohd, rmw_zenohd on "
     "7447?): stop it, or give --listen tcp/127.0.0.1:<free port> (and --connect to it)"),
    ("Unable to connect to any of",
     "nothing answers there: start the router/center first, check the address, or run as a "
     "peer (--mode peer) that waits for it"),
    ("invalid port value", "an endpoint's port must be a number 1-65535, e.g. tcp/10.0.0.1:7447"),
    ("invalid socket address",
     "an endpoint must be '<proto>/<host>:<port>', e.g. tcp/10.0.0.1:7447"),
)


def zenoh_error_text(message: str) -> str:
    """Zenoh's error message without its Rust source locations, plus what to do if known."""
    text = _RUST_LOCATION.sub("", message).strip().rstrip(".")
    for needle, hint in _ZENOH_HINTS:
        if needle in message:
            return f"zenoh: {text}; {hint}"
    return f"zenoh: {text}"


def user_error_text(exc: BaseException) -> str | None:
    """The one line for a user error, or None when `exc` is a bug (keep its traceback)."""
    if isinstance(exc, MrmapError):
        return str(exc)
    if type(exc).__name__ == "ZError" and type(exc).__module__.startswith("zenoh"):
        return zenoh_error_text(str(exc))
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        return f"{where}{exc.strerror or exc}"
    if isinstance(exc, SystemExit) and isinstance(exc.code, str):
        return exc.code
    return None

"""Run `ip`, `nft` and `tc`, turning a failure into a NetnsError that names the command."""

from __future__ import annotations

import subprocess

from mrmap.deploy.netns.errors import NetnsError

COMMAND_TIMEOUT_S = 10.0


def run(argv: list[str], *, stdin: str | None = None, check: bool = True) -> str:
    """Run one admin command; returns its stdout. Raises NetnsError (with stderr) on failure."""
    try:
        done = subprocess.run(
            argv, input=stdin, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetnsError(f"`{' '.join(argv)}` could not run: {exc}") from exc
    if check and done.returncode != 0:
        raise NetnsError(
            f"`{' '.join(argv)}` failed (exit {done.returncode}): {done.stderr.strip()}"
        )
    return done.stdout


def in_netns(namespace: str, argv: list[str]) -> list[str]:
    """The argv that runs `argv` inside `namespace` (ip netns exec setns()es, then execs)."""
    return ["ip", "netns", "exec", namespace, *argv]

"""What each host of a fleet holds: `DIR/hosts/<host>/` with `ca.pem`, `fleet.json` (a
router's access control is generated from it) and only that host's own identities' key +
certificate, so a host that is taken over leaks only its own rights (never `ca.key`, never
another identity's key). `mrmap certs` writes them beside the full set; a host is given its
folder, and `--secure DIR/hosts/<host>` there.

    hosts/fleet/    center, router        (the fleet router and the center)
    hosts/<robot>/  <robot>, <robot>-router (its agent and driver, its host's router)
    hosts/viewer/   viewer
"""

from __future__ import annotations

import shutil
from pathlib import Path

from .certs import CA_NAME, CENTER, FLEET_FILE, ROUTER, VIEWER, Fleet, robot_router_identity

HOSTS_DIR = "hosts"
FLEET_HOST = "fleet"
VIEWER_HOST = "viewer"


def host_identities(fleet: Fleet) -> dict[str, tuple[str, ...]]:
    """Host folder name -> the identities whose keys it holds."""
    hosts = {FLEET_HOST: (CENTER, ROUTER), VIEWER_HOST: (VIEWER,)}
    for robot in fleet.robots:
        hosts[robot] = (robot, robot_router_identity(robot))
    return hosts


def host_dir(certs_dir: str | Path, host: str) -> Path:
    return Path(certs_dir) / HOSTS_DIR / host


def write_host_bundles(certs_dir: str | Path, fleet: Fleet) -> dict[str, Path]:
    """(Re)write every host's folder from the full set in certs_dir; returns them by host."""
    certs_dir = Path(certs_dir)
    out = {}
    for host, identities in host_identities(fleet).items():
        dest = host_dir(certs_dir, host)
        dest.mkdir(parents=True, exist_ok=True)
        dest.chmod(0o700)
        shutil.copyfile(certs_dir / f"{CA_NAME}.pem", dest / f"{CA_NAME}.pem")
        shutil.copyfile(certs_dir / FLEET_FILE, dest / FLEET_FILE)
        for identity in identities:
            shutil.copyfile(certs_dir / f"{identity}.pem", dest / f"{identity}.pem")
            _copy_private(certs_dir / f"{identity}.key", dest / f"{identity}.key")
        out[host] = dest
    return out


def _copy_private(src: Path, dest: Path) -> None:
    """A key copied 0600 from its first byte on (as deploy.certs writes them)."""
    import os

    data = src.read_bytes()
    dest.unlink(missing_ok=True)
    fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)

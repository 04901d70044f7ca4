"""The built-in page in a real headless Chromium: a center, two paced agents and `mrmap view`
as processes (Zenoh on loopback, own ports); the page draws the map where the center has it
(occupied cells dark, free ones light) and the robot markers move. Screenshots are saved in
the test's tmp folder."""

import io
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.center.mapfiles import SNAPSHOT_NAME, load_snapshot
from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import (
    ChildProcesses,
    agent_argv,
    center_argv,
    cli_argv,
    free_port,
    wait_for,
    wait_for_port,
)
from mrmap.deploy.viewer.idle_policy import (
    is_zenoh_runtime_thread,
    thread_ids,
    thread_name,
    threads_not_idle,
)

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
CHROME_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1600,1300")

pytestmark = [pytest.mark.integration, pytest.mark.skipif(
    not (CHROMIUM.exists() and CHROMEDRIVER.exists()) or shutil.which("chromium") is None,
    reason="needs Debian's chromium and chromium-driver (/usr/bin/chromium, "
           "/usr/bin/chromedriver; .ci/run installs them)")]


def _browser(tmp_path: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROME_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)


def _screenshot(driver, path: Path) -> np.ndarray:
    from PIL import Image

    png = driver.get_screenshot_as_png()
    path.write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)


def _markers(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the robots' marker colour (pure red, page.html MARKER_COLOR)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > 200) & (g < 60) & (b < 60)


def _map_cells(store, threshold: float, occupied: bool, limit: int, rng) -> np.ndarray:
    """World centres [m] (k x 2) of level-0 cells with log-odds beyond +-threshold."""
    g = store.geometry
    points = []
    for lv, tx, ty in store.all_tiles():
        if lv != 0:
            continue
        data, _ = store.tile(0, tx, ty)
        jj, ii = np.nonzero(data > threshold if occupied else data < -threshold)
        x, y = g.cell_center(0, tx * g.tile_size + ii, ty * g.tile_size + jj)
        points.append(np.stack([x, y], axis=1))
    pts = np.concatenate(points)
    return pts[rng.choice(len(pts), min(limit, len(pts)), replace=False)]


def test_page_draws_the_map_and_moving_robots(tmp_path):
    port, http_port = free_port(), free_port()
    cfg = CenterConfig(robots=tuple(RobotEntry(f"r{k}", (0.0, 0.0, 0.0)) for k in range(3)),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.2)
    (tmp_path / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    driver = None
    try:
        children.start("center", center_argv(tmp_path / "center.toml", port))
        children.start("viewer", cli_argv("view", "--connect", f"tcp/127.0.0.1:{port}",
                                          "--listen", "tcp/127.0.0.1:0",
                                          "--http", f"127.0.0.1:{http_port}",
                                          # a free port: other runs may hold the default
                                          "--foxglove", f"127.0.0.1:{free_port()}"))
        wait_for_port(http_port, 60, children)
        # an observer by default: every thread of the viewer under SCHED_IDLE but Zenoh's
        # own (idle_policy), which keep its links to the fleet drained
        viewer_pid = children.procs["viewer"].pid
        normal = threads_not_idle(viewer_pid)
        assert normal and all(is_zenoh_runtime_thread(t, viewer_pid) for t in normal), \
            [thread_name(t, viewer_pid) for t in normal]
        assert len(thread_ids(viewer_pid)) > len(normal)
        opts = DemoOptions(robots=3)  # paced: the robots move in real time
        for rid in ("r0", "r1"):
            children.start(f"agent_{rid}", agent_argv(opts, rid, port, tmp_path / "agents",
                                                      duration=25.0))
        driver = _browser(tmp_path)
        driver.get(f"http://127.0.0.1:{http_port}/")

        def page(script):
            return driver.execute_script("return window.mrmapView." + script)
        wait_for(lambda: page("tiles()") >= 8 and
                 sum(r["pose"] is not None for r in page("robots()")) == 2,
                 300, "tiles and two robots on the page", children, period_s=0.5)
        time.sleep(2.0)  # a second of fitting to the map's growing bounds
        driver.execute_script("window.mrmapView.freeze()")
        first = _screenshot(driver, tmp_path / "page_1.png")
        time.sleep(3.0)
        second = _screenshot(driver, tmp_path / "page_2.png")
        a, b = _markers(first), _markers(second)
        assert a.sum() > 20 and b.sum() > 20, "no robot markers drawn"
        assert (a & ~b).sum() > 10, "the robot markers did not move in 3 s"
        # each robot's latest scan reached the page (x, y pairs in cm, decimated beams)
        assert all(r["scanPoints"] > 50 for r in page("robots()")), page("robots()")

        for rid in ("r0", "r1"):
            assert children.procs[f"agent_{rid}"].wait(240) == 0, \
                children.log_tail(f"agent_{rid}")
        time.sleep(1.5)  # the last tiles through the viewer to the page
        assert children.stop("center", 60) == 0
        driver.execute_script("window.mrmapView.layers({robots: false, scans: false, "
                              "trails: false}); window.mrmapView.fit(); "
                              "document.getElementById('panel').style.display = 'none'")
        time.sleep(0.5)
        final = _screenshot(driver, tmp_path / "page_map.png")
        gray = final.mean(axis=2)
        store = load_snapshot(tmp_path / "center" / SNAPSHOT_NAME)
        rng = np.random.default_rng(0)
        h, w = gray.shape
        # a wall is one cell, about a pixel here: an occupied cell may land beside its pixel
        darkest = np.min([np.roll(gray, (dy, dx), axis=(0, 1)) for dy in (-1, 0, 1)
                          for dx in (-1, 0, 1)], axis=0)
        for occupied, want in ((True, lambda sx, sy: darkest[sy, sx] < 100),
                               (False, lambda sx, sy: gray[sy, sx] > 200)):
            cells = _map_cells(store, 2.0, occupied, 400, rng)
            hits = 0
            for x, y in cells:
                sx, sy = driver.execute_script(
                    "return window.mrmapView.worldToScreen(arguments[0], arguments[1])",
                    float(x), float(y))
                sx, sy = int(sx), int(sy)
                assert 0 <= sx < w and 0 <= sy < h, "the fitted view leaves out map cells"
                hits += want(sx, sy)
            assert hits >= 0.85 * len(cells), \
                f"{hits} of {len(cells)} {'occupied' if occupied else 'free'} cells drawn so"
    finally:
        if driver is not None:
            driver.quit()
        children.stop_all()

"""The live map in a real browser (headless Chromium + selenium) against the daemon flying the stub."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.remote.webdriver import WebDriver
from selenium.webdriver.support.ui import WebDriverWait

from tests.status_flight import SPACING_M, flying

pytestmark = pytest.mark.integration

N_VEHICLES = 3
PAGE_TIMEOUT_S = 20.0
MOVE_GAP_S = 1.5  # between the two reads of a marker: about 10 m of flight
SCREENSHOT_ENV = "COMPANION_MAP_SCREENSHOT"  # scripts/screenshot-map: where to save the page
SCREENSHOT_AFTER_S = 20.0  # flown before the screenshot: trails, and the obstacle being passed
# Chromium as root in a container: no sandbox, no GPU, and nothing that reaches the network.
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--window-size=1400,800")


def executable(*names: str) -> str:
    for n in names:
        found = shutil.which(n)
        if found:
            return found
    raise AssertionError(f"{names[0]} missing: scripts/test installs chromium and chromium-driver")


@pytest.fixture
def browser() -> Iterator[WebDriver]:
    opts = webdriver.ChromeOptions()
    opts.binary_location = executable("chromium", "chromium-browser")
    profile = tempfile.mkdtemp(prefix="companion-chromium-")
    for a in (*CHROMIUM_ARGS, f"--user-data-dir={profile}"):
        opts.add_argument(a)
    driver = webdriver.Chrome(options=opts, service=Service(executable("chromedriver")))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def markers(driver: WebDriver) -> dict[str, tuple[float, float, str]]:
    """Each shown vehicle marker: id -> (east, north, SVG transform)."""
    out = {}
    for g in driver.find_elements(By.CSS_SELECTOR, "#layer-vehicles g.vehicle"):
        e, n = g.get_attribute("data-e"), g.get_attribute("data-n")
        if e and n and g.is_displayed():
            out[str(g.get_attribute("data-id"))] = (float(e), float(n), str(g.get_attribute("transform")))
    return out


def test_map_shows_every_vehicle_and_they_move(tmp_path: Path, browser: WebDriver) -> None:
    with flying(tmp_path, n=N_VEHICLES) as f:
        browser.get(f.url + "/")
        WebDriverWait(browser, PAGE_TIMEOUT_S).until(lambda d: len(markers(d)) == N_VEHICLES)
        first = markers(browser)
        time.sleep(MOVE_GAP_S)
        second = markers(browser)
        rows = browser.find_elements(By.CSS_SELECTOR, "#vehicles tbody tr")
        summary = browser.find_element(By.ID, "summary").text
        conn = browser.find_element(By.ID, "conn").text
        resources = browser.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)")
        obstacles = browser.find_elements(By.CSS_SELECTOR, "#layer-geometry circle.obstacle")
        rings = [r for r in browser.find_elements(By.CSS_SELECTOR, "#layer-rings circle.ring-danger")
                 if r.is_displayed()]
        shot = os.environ.get(SCREENSHOT_ENV)
        if shot:
            time.sleep(SCREENSHOT_AFTER_S)
            browser.save_screenshot(shot)
    assert sorted(first) == sorted(second) == [str(k + 1) for k in range(N_VEHICLES)]
    for vid in first:
        e0, n0, t0 = first[vid]
        e1, n1, t1 = second[vid]
        assert n1 > n0 + 2.0, (vid, first[vid], second[vid])  # flying north
        assert abs(e1 - SPACING_M * (int(vid) - 1)) < 30.0 and abs(e1 - e0) < 5.0  # in its lane
        assert t1 != t0  # the marker itself moved on the map
    assert conn == "live"
    assert summary.startswith(f"{N_VEHICLES} vehicles ({N_VEHICLES} healthy)")
    assert [r.find_elements(By.TAG_NAME, "td")[0].text for r in rows] == ["1", "2", "3"]
    assert [r.find_elements(By.TAG_NAME, "td")[2].text for r in rows] == ["healthy"] * N_VEHICLES
    assert len(obstacles) == 1 and len(rings) == N_VEHICLES
    # Nothing but the daemon's own page, script and style: the map works offline.
    assert resources and all(str(u).startswith(f.url + "/") for u in resources), resources

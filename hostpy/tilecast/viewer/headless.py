"""Headless chromium through selenium, for the viewer's browser tests, bench/viewer_latency.py and
the screenshot in the docs: Debian's `chromium` and `chromium-driver` (.ci/run installs them)."""
from __future__ import annotations

import shutil
import time

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def find_chromium():
    """(browser, chromedriver) paths, or None where either is missing."""
    browser = next((shutil.which(n) for n in BROWSERS if shutil.which(n)), None)
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


def chrome(window=(1300, 900), downloads=None):
    """A headless selenium Chrome driver on Debian's chromium; downloads go to `downloads`."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    found = find_chromium()
    if found is None:
        raise RuntimeError("no chromium and chromedriver on PATH (apt-get install chromium chromium-driver)")
    opts = Options()
    opts.binary_location = found[0]
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={window[0]},{window[1]}"):
        opts.add_argument(arg)
    if downloads is not None:
        opts.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                               "download.prompt_for_download": False})
    d = webdriver.Chrome(options=opts, service=Service(found[1]))
    if downloads is not None:
        try:
            d.execute_cdp_cmd("Page.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
        except Exception:    # older drivers: the preference above is enough
            pass
    return d


def wait(predicate, timeout=60, what="condition"):
    """predicate()'s first true value, polled every 50 ms; AssertionError after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def displayed_frames(d):
    """The frames the page has shown, oldest first: {id, coarse, width, height, ms (input to
    display, measured in the page with performance.now()), render_ms, phase1_ms, phase2_ms}."""
    return d.execute_script("return window.tilecast ? window.tilecast.latencies : []")

"""Headless Chromium for testing the project's static web pages (test support, kernel).

Every page the project writes (the leaderboard, the demo's index, the user study) is tested by
loading it in Debian's `chromium` through selenium 4.40 and `chromedriver`, headless:

    from cuboidmaps.testing_browser import chrome_driver, images_loaded, open_page
    with chrome_driver() as driver:
        open_page(driver, out_dir / "index.html")
        assert images_loaded(driver) == []        # every <img> decoded
        cells = table_cells(driver, "#overall")   # the table as text, row by row

`chrome_driver()` skips the calling test (pytest.skip) when the browser or its driver is not
installed, so a machine without them reports the page tests as skipped, never as passed.
Pages are opened from file:// URLs: they must work with no server and no network.
"""
from __future__ import annotations

import contextlib
import shutil
from pathlib import Path
from typing import Iterator

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
#: Headless, and able to run as root in a container (no sandbox, no /dev/shm of 64 MB).
CHROME_ARGS = ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
               "--allow-file-access-from-files", "--window-size=1280,1024")


def _binary(default: str, name: str) -> str | None:
    return default if Path(default).is_file() else shutil.which(name)


@contextlib.contextmanager
def chrome_driver(*, page_load_timeout: float = 30.0) -> Iterator["object"]:
    """A headless selenium Chrome WebDriver on /usr/bin/chromium, quit on exit.

    Skips the running pytest test when chromium, chromedriver or selenium is missing."""
    browser = _binary(CHROMIUM, "chromium")
    driver_bin = _binary(CHROMEDRIVER, "chromedriver")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:  # pragma: no cover - selenium is in the pinned stack
        browser = None
    if browser is None or driver_bin is None:
        import pytest
        pytest.skip("headless Chromium not installed (apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for a in CHROME_ARGS:
        opts.add_argument(a)
    driver = webdriver.Chrome(service=Service(executable_path=driver_bin), options=opts)
    driver.set_page_load_timeout(page_load_timeout)
    try:
        yield driver
    finally:
        driver.quit()


def open_page(driver, path: str | Path) -> None:
    """Load a local HTML file and wait until the document and all its images have finished
    loading (document.readyState == 'complete')."""
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(Path(path).resolve().as_uri())
    WebDriverWait(driver, 30).until(lambda d: d.execute_script("return document.readyState") == "complete")


def images_loaded(driver) -> list[str]:
    """The src of every <img> on the page that did not decode (naturalWidth == 0 once the page
    has loaded); [] when every image loaded."""
    return driver.execute_script("""
        const imgs = Array.from(document.images);
        return imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute('src'));
    """)


def image_count(driver) -> int:
    """How many <img> elements the page has."""
    return int(driver.execute_script("return document.images.length"))


def table_cells(driver, selector: str) -> list[list[str]]:
    """The text of every cell of the table matched by a CSS selector, row by row (header rows
    included, in document order)."""
    return driver.execute_script("""
        const t = document.querySelector(arguments[0]);
        if (!t) return null;
        return Array.from(t.rows).map(r => Array.from(r.cells).map(c => c.textContent.trim()));
    """, selector)


def broken_links(driver) -> list[str]:
    """The href of every local <a> whose target file does not exist (checked with a
    synchronous file:// request; http(s) and in-page anchors are skipped)."""
    return driver.execute_script("""
        const bad = [];
        for (const a of document.querySelectorAll('a[href]')) {
            const h = a.getAttribute('href');
            if (/^(https?:|#|mailto:)/.test(h)) continue;
            const x = new XMLHttpRequest();
            // file:// answers status 0 for a file that exists and throws for one that does not
            try { x.open('GET', a.href, false); x.send(); if (x.status !== 0 && x.status !== 200) bad.push(h); }
            catch (e) { bad.push(h); }
        }
        return bad;
    """)

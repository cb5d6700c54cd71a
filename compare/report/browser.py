"""A page opened in headless Chromium, as a person would see it: its text, its images,
its console errors, and a screenshot.

Drives the system's Chromium (Debian's ``chromium`` package, or the program named
by ``AOA_CHROMIUM``) through Playwright for Python (``pip install playwright``;
no browser download: ``executable_path`` points at the installed one).  Used by
the report's browser test and by ``docs/scripts/screenshot_report.py``.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from models import InputError

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
VIEWPORT = {"width": 1280, "height": 900}  # CSS pixels
LOAD_TIMEOUT_S = 60.0  # for the page and its inline images to load

# every <img>: whether it finished loading, and its intrinsic size in pixels
IMAGES_JS = """() => Array.from(document.images).map(i => ({src: i.currentSrc.slice(0, 40), complete: i.complete,
  width: i.naturalWidth, height: i.naturalHeight}))"""


def find_chromium() -> str | None:
    """The Chromium program to drive: ``AOA_CHROMIUM`` if set, else the first of
    ``CANDIDATES`` on the PATH; None if there is none."""
    named = os.environ.get("AOA_CHROMIUM")
    if named:
        return named if Path(named).is_file() or shutil.which(named) else None
    return next((found for found in map(shutil.which, CANDIDATES) if found), None)


def browser_problem() -> str | None:
    """Why no page can be opened here (no Chromium, no Playwright), or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright for Python is not installed (pip install playwright)"
    named = os.environ.get("AOA_CHROMIUM")
    if named and find_chromium() is None:
        return f"AOA_CHROMIUM names {named}, which is not a program here"
    if find_chromium() is None:
        return ("no Chromium found (apt-get install chromium, or name the program in AOA_CHROMIUM; "
                f"looked for {', '.join(CANDIDATES)})")
    return None


@dataclass
class PageCheck:
    """What a page showed: its title and text, each image's load state and size, the
    console errors and uncaught exceptions, and every request it made that was not
    for the page itself (a self-contained page makes none; ``open_page`` lets none of
    them through, so a page that makes one never reaches the network)."""

    title: str
    text: str
    images: list = field(default_factory=list)  # dicts: src (its start), complete, width, height
    console_errors: list = field(default_factory=list)
    requests: list = field(default_factory=list)
    result: object = None  # what the ``evaluate`` script of ``open_page`` returned


def open_page(page_path, screenshot=None, full_page: bool = True, evaluate: str | None = None,
              height_px: int | None = None) -> PageCheck:
    """Open the local HTML file ``page_path`` in headless Chromium, wait for it and its
    images to load, and return what it showed (``PageCheck``); with ``screenshot``, write
    a PNG of it there (the whole page if ``full_page``, else the first screen; with
    ``height_px``, the page's top that many CSS pixels high), before
    ``evaluate`` (a JavaScript function, run in the page last; its result is
    ``PageCheck.result``) changes anything.  No Chromium or no Playwright: an
    ``InputError`` saying which."""
    problem = browser_problem()
    if problem:
        raise InputError(problem)
    from playwright.sync_api import sync_playwright

    url = Path(page_path).resolve().as_uri()
    errors, requests = [], []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=find_chromium(), headless=True)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.on("pageerror", lambda exc: errors.append(f"uncaught: {exc}"))
            page.on("request", lambda req: requests.append(req.url) if req.url != url else None)
            page.route("**/*", lambda route: route.continue_() if route.request.url == url else route.abort())
            page.goto(url, wait_until="load", timeout=LOAD_TIMEOUT_S * 1e3)
            page.wait_for_function("() => Array.from(document.images).every(i => i.complete)",
                                   timeout=LOAD_TIMEOUT_S * 1e3)
            check = PageCheck(page.title(), page.inner_text("body"), page.evaluate(IMAGES_JS), errors, requests)
            if screenshot is not None:
                clip = None if height_px is None else {"x": 0, "y": 0, "width": VIEWPORT["width"], "height": height_px}
                page.screenshot(path=str(screenshot), full_page=full_page or clip is not None, clip=clip)
            if evaluate is not None:
                check.result = page.evaluate(evaluate)
        finally:
            browser.close()
    return check

"""Open the built documentation site in a real headless Chromium and check that it renders.

    python docs/check_site.py docs/_build/html [--screenshots docs/screenshots]

The home page must show the architecture picture (decoded, not a broken image) and the "where
things live" table, and the API page of the core must show the ``Foveator`` class with its
signature and docstring; each page is also checked for a console error or a request that failed.
``--screenshots`` writes a PNG of each page there (``docs/screenshots/`` holds the committed ones).
Chromium is Debian's (``apt-get install chromium``, at ``/usr/bin/chromium`` or ``$CHROMIUM``),
driven by Playwright (the ``docs`` extra); Playwright's own browser download is not used.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

FOVEATOR = "dl.py.class:has(> dt#fovit\\.foveate\\.Foveator)"  # its entry on the API page


class SiteError(AssertionError):
    """A page of the built site does not render what it should."""


def _open(context: Any, url: str) -> tuple[Any, list[str]]:
    """A page at ``url`` once loaded, and the problems it reported while loading."""
    page = context.new_page()
    problems: list[str] = []
    page.on(
        "console",
        lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None,
    )
    page.on("pageerror", lambda error: problems.append(f"script error: {error}"))
    page.on("requestfailed", lambda request: problems.append(f"failed to load {request.url}"))
    page.goto(url, wait_until="load")
    return page, problems


def check_home(page: Any) -> str:
    """The architecture picture is decoded and laid out, and the module table has its rows."""
    picture = page.locator("img[src$='architecture.png']")
    if picture.count() != 1:
        raise SiteError(f"the home page has {picture.count()} architecture pictures, expected 1")
    width = picture.evaluate("img => img.complete ? img.naturalWidth : 0")
    shown = picture.bounding_box()
    if width < 500 or shown is None or shown["width"] < 300:
        raise SiteError(f"the architecture picture did not render (natural width {width}, {shown})")
    table = page.locator("table", has_text="fovit.foveate").first
    rows = table.locator("tbody tr").count()
    if rows < 15 or not table.is_visible():
        raise SiteError(f"the home page's module table shows {rows} rows, expected at least 15")
    return (
        f"architecture picture {width} px wide, shown at {shown['width']:.0f} px; table {rows} rows"
    )


def check_api(page: Any) -> str:
    """The Foveator's entry renders with its signature, docstring and methods."""
    entry = page.locator(FOVEATOR)
    if entry.count() != 1 or not entry.is_visible():
        raise SiteError("the API page does not show fovit.foveate.Foveator")
    signature = entry.locator("dt").first.inner_text()
    if "pattern" not in signature or "subpixel" not in signature:
        raise SiteError(f"the Foveator's signature lacks its arguments: {signature!r}")
    methods = [
        name
        for name in ("image_boxes", "shift", "forward")
        if entry.locator(f"dt#fovit\\.foveate\\.Foveator\\.{name}").count() == 1
    ]
    if len(methods) != 3:
        raise SiteError(f"the Foveator's entry lists only the methods {methods}")
    body = entry.locator("dd").first.inner_text()
    if "gaze" not in body:
        raise SiteError("the Foveator's docstring is missing from its entry")
    return f"Foveator entry with {', '.join(methods)}"


def _region(page: Any, first: str, last: str, most: int = 1800) -> dict[str, float]:
    """The full width of the page from the top of ``first`` to the bottom of ``last`` (at most
    ``most`` pixels), in page coordinates (the page is not scrolled)."""
    top = page.locator(first).first.bounding_box()
    bottom = page.locator(last).first.bounding_box()
    if top is None or bottom is None:
        raise SiteError(f"{first!r} or {last!r} is not laid out")
    height = min(bottom["y"] + bottom["height"] - top["y"] + 16, most)
    return {
        "x": 0,
        "y": max(top["y"] - 16, 0),
        "width": page.viewport_size["width"],
        "height": height,
    }


def check_site(site: Path, screenshots: Path | None = None) -> list[str]:
    """Check the home page and the core's API page of the built ``site``; returns what was seen."""
    from playwright.sync_api import sync_playwright

    chromium = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    # page -> (file, its check, the first and last element its screenshot shows)
    pages = {
        "home": ("index.html", check_home, ("section#architecture", "section#where-things-live")),
        "api": ("api/fovit.html", check_api, (FOVEATOR, FOVEATOR)),
    }
    seen = []
    # a fresh profile each time (--user-data-dir), removed afterwards
    with tempfile.TemporaryDirectory(prefix="fovit-site-") as profile, sync_playwright() as driver:
        context = driver.chromium.launch_persistent_context(
            profile,
            executable_path=chromium,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 1200},
        )
        try:
            for name, (path, check, shown) in pages.items():
                if not (site / path).is_file():
                    raise SiteError(f"{site / path} does not exist: build the site first")
                page, problems = _open(context, (site / path).resolve().as_uri())
                seen.append(f"{path}: {check(page)}")
                if problems:
                    raise SiteError(f"{path}: " + "; ".join(problems))
                if screenshots is not None:
                    screenshots.mkdir(parents=True, exist_ok=True)
                    page.screenshot(
                        path=str(screenshots / f"site_{name}.png"),
                        full_page=True,
                        clip=_region(page, *shown),
                    )
        finally:
            context.close()
    return seen


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("site", type=Path, help="the built HTML folder (sphinx -b html output)")
    parser.add_argument(
        "--screenshots", type=Path, help="write site_home.png and site_api.png here"
    )
    args = parser.parse_args(argv)
    try:
        seen = check_site(args.site, args.screenshots)
    except SiteError as error:
        parser.exit(1, f"{parser.prog}: {error}\n")
    print("\n".join(seen))
    return 0


if __name__ == "__main__":
    sys.exit(main())

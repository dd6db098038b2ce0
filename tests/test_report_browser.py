"""The report opened in a real headless Chromium (Debian's package, never a downloaded one).

Needs ``/usr/bin/chromium`` (``.ci/run`` installs Debian's package) and Python Playwright
(the ``browser`` extra, which ``make test-browser`` installs), whose driver ships inside its
wheel; ``playwright install`` is never run. Under CI (``CI=true``) a missing browser fails
the test instead of skipping it, so CI cannot pass without having opened the page.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

CHROMIUM = Path(os.environ.get("BRAKEDIST_CHROMIUM", "/usr/bin/chromium"))
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
LAPTOP = {"width": 1280, "height": 800}


@pytest.fixture(scope="module")
def report_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A quick run with its report (about 20 s)."""
    in_ci = os.environ.get("CI", "").lower() == "true"
    if not CHROMIUM.exists():
        msg = f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)"
        pytest.fail(msg) if in_ci else pytest.skip(msg)
    if in_ci:
        import playwright.sync_api  # noqa: F401 - must be there in CI
    else:
        pytest.importorskip(
            "playwright.sync_api", reason="the browser extra (playwright) is not installed"
        )
    cache = tmp_path_factory.mktemp("cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("BRAKEDIST_CACHE", str(cache))
    mp.setenv("MPLCONFIGDIR", str(tmp_path_factory.mktemp("mpl")))
    try:
        from brakedist.experiments.reproduce import reproduce

        run = tmp_path_factory.mktemp("run") / "quick"
        reproduce(None, run, "quick", progress=False, report=True)
    finally:
        mp.undo()
    assert (run / "report.html").is_file()
    return run


def test_report_in_headless_chromium(report_run: Path, tmp_path: Path):
    from playwright.sync_api import sync_playwright

    results = json.loads((report_run / "results.json").read_text())
    profile = tmp_path / "chromium-profile"  # a fresh user data dir
    profile.mkdir()
    errors: list[str] = []
    requests: list[str] = []
    shot = tmp_path / "report_screenshot.png"
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            headless=True,
            args=ARGS,
            viewport=LAPTOP,
        )
        try:
            page = ctx.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto((report_run / "report.html").as_uri(), wait_until="load")
            images = page.evaluate(
                "() => Array.from(document.images).map(i => "
                "({w: i.naturalWidth, h: i.naturalHeight, ok: i.complete, alt: i.alt}))"
            )
            pairs = page.evaluate(
                "() => Array.from(document.querySelectorAll('#results-table tr[data-model]'))"
                ".map(r => [r.dataset.model, r.dataset.protocol])"
            )
            widths = page.evaluate(
                "() => [document.documentElement.scrollWidth, window.innerWidth,"
                " document.querySelector('main').getBoundingClientRect().width]"
            )
            page.screenshot(path=str(shot), full_page=True)
        finally:
            ctx.close()

    assert errors == [], f"console errors: {errors}"
    # Everything on the page is inline: the only request is the page itself.
    assert all(u.startswith(("file:", "data:")) for u in requests), requests
    assert len(images) >= 6, images
    bad = [i for i in images if not (i["ok"] and i["w"] > 0 and i["h"] > 0)]
    assert not bad, f"images not decoded: {bad}"
    expected = [[r["model"], r["protocol"]] for r in results["rows"]]
    assert sorted(pairs) == sorted(expected)
    assert len(pairs) == len(results["rows"])
    # Reads well at a laptop's width: no sideways scroll, a column at most ~1100 px.
    scroll_w, inner_w, main_w = widths
    assert scroll_w <= inner_w
    assert main_w <= 1100
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    keep = os.environ.get("BRAKEDIST_KEEP_SCREENSHOT")
    if keep:  # for a person who wants to look (never in CI by default)
        shutil.copy(shot, keep)

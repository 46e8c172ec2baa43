"""Suite-wide settings and fixtures. Shared helpers live in tests/helpers.py.

`browser` / `browser_page`: Debian's headless Chromium driven by Playwright (never `playwright install`),
skipped where it is missing; a JavaScript error on the page fails the test.

Hypothesis profiles for the property-based fuzz tests (tests/test_fuzz.py): `default` keeps the
default test command quick; `long` is the thorough run, `10k` a 10,000-example one:
    .venv/bin/python -m pytest tests/test_fuzz.py --hypothesis-profile=long
"""
import tempfile
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, settings

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]

settings.register_profile("default", max_examples=150, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=50000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("10k", max_examples=10000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("default")


@pytest.fixture()
def browser(tmp_path):
    """A Chromium context and page: SimpleNamespace(context, page, errors)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed (pip install -e '.[test]')")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} missing and scripts/setup could not install Debian's chromium (apt-get)")
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            user_data_dir=tempfile.mkdtemp(prefix="chromium-", dir=tmp_path), executable_path=CHROMIUM,
            headless=True, args=LAUNCH_ARGS, viewport={"width": 1320, "height": 900})
        errors: list[str] = []
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield SimpleNamespace(context=context, page=page, errors=errors)
            assert errors == [], f"JavaScript errors on the page: {errors}"
        finally:
            context.close()


@pytest.fixture()
def browser_page(browser):
    return browser.page

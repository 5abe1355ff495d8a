"""Headless Chromium for the browser tests: Debian's ``chromium`` driven by Playwright for Python.

The tests fail, never skip, when the browser is missing: ``.ci/run`` installs it.
"""

from __future__ import annotations

import shutil

import pytest


def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail("headless Chromium is missing: apt-get install -y chromium (.ci/run does this)")
    return path


def launch(playwright):
    """A headless Chromium browser (sandbox off: CI runs as root)."""
    return playwright.chromium.launch(executable_path=chromium_path(), headless=True,
                                      args=["--no-sandbox", "--disable-gpu"])

"""The newest published leaderboard.html in a real browser: columns sort, no console errors, no network."""

from __future__ import annotations

from pathlib import Path

import pytest

from browser import launch

from playwright.sync_api import sync_playwright

FOLDER = Path(__file__).resolve().parents[1] / "leaderboards"
#: the newest published leaderboard (as tests/test_leaderboard_published.py picks it)
PAGE = max(FOLDER.glob("hirl-v*"), key=lambda p: int(p.name.split("-v")[1])) / "leaderboard.html"

pytestmark = pytest.mark.browser


def _column(page, col: int) -> list[str]:
    return page.eval_on_selector(
        "table.lb", f"t => Array.from(t.tBodies[0].rows).map(r => r.cells[{col}].getAttribute('data-v'))"
    )


def test_leaderboard_sorts_by_a_column_without_console_errors_or_network_requests():
    url = PAGE.as_uri()
    errors: list[str] = []
    requests: list[str] = []
    with sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url))
        page.goto(url)
        heads = page.eval_on_selector("table.lb", "t => Array.from(t.tHead.rows[0].cells).map(c => c.textContent)")
        col = heads.index("interventions / session")
        before = _column(page, col)
        page.click(f"table.lb >> thead th:nth-child({col + 1})")
        asc = _column(page, col)
        page.click(f"table.lb >> thead th:nth-child({col + 1})")
        desc = _column(page, col)
        name = heads.index("teacher")
        page.click(f"table.lb >> thead th:nth-child({name + 1})")
        names = _column(page, name)
        in_order = page.eval_on_selector(
            "table.lb", f"t => Array.from(t.tBodies[0].rows).map(r => r.cells[{name}].getAttribute('data-v'))"
            ".every((v, i, a) => i === 0 || a[i - 1].localeCompare(v) <= 0)")
        order = page.eval_on_selector("table.lb", f"t => t.tHead.rows[0].cells[{name}].getAttribute('data-order')")
        browser.close()
    numbers = [float(v) for v in asc if v != ""]
    assert len(numbers) > 5 and sorted(before, key=str) == sorted(asc, key=str)  # same rows, reordered
    assert numbers == sorted(numbers) and numbers != [float(v) for v in before if v != ""]
    assert [float(v) for v in desc if v != ""] == sorted(numbers, reverse=True)
    assert in_order and len(set(names)) > 5
    assert order == "asc"
    assert errors == []
    assert requests == [url]  # the page itself, nothing else

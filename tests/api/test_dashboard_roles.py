"""The dashboard with ``protect_reads`` (issue 30 item 4), in Chromium: nothing is read
without a key; a viewer's key entered in the header shows the cell, the camera and the
jobs (the page's fetches send it, and its read cookie serves the camera's stream), and
a jog with it is refused, naming the role."""

from __future__ import annotations

import re
from collections.abc import Callable

from playwright.sync_api import expect

from .browser import open_dashboard
from .support import TWO_BRICKS, Running, submit, wait_state

VIEWER, OPERATOR = "viewer-key-0123456789", "operator-key-0123456789"


def test_a_viewer_key_opens_the_dashboard_s_reads(make_server: Callable[..., Running]) -> None:
    running = make_server(
        api_keys=[
            {"name": "screen", "key": VIEWER, "role": "viewer"},
            {"name": "olga", "key": OPERATOR, "role": "operator"},
        ],
        protect_reads=True,
    )
    job = submit(running.client, TWO_BRICKS, **{"X-API-Key": OPERATOR})["id"]
    wait_state(running.new_client(headers={"X-API-Key": VIEWER}), job, {"completed"})
    with open_dashboard(running.url) as d:
        page = d.page
        jobs = page.get_by_test_id("jobs")
        expect(jobs.locator("[data-state=completed]")).to_have_count(0)  # 401s: nothing read
        page.get_by_label("API key").fill(VIEWER)
        page.get_by_label("API key").press("Enter")
        expect(page.locator("#key-state")).to_have_text("saved")
        expect(jobs.locator("[data-state=completed]")).to_have_count(1, timeout=20_000)
        expect(page.get_by_test_id("camera")).to_have_attribute(
            "src", re.compile(r"^blob:"), timeout=20_000
        )
        cookies = {c["name"]: c for c in page.context.cookies()}
        assert cookies["eif_key"]["httpOnly"]
        page.get_by_text("1 mm", exact=True).click()
        page.get_by_role("button", name="jog x plus").click()
        expect(page.locator("#jog-msg")).to_contain_text("the key 'screen' is a viewer's")
        assert d.errors == []

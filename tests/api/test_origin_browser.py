"""Another origin's page in the operator's browser cannot change the cell (Chromium).

The service runs on 127.0.0.1 with its default settings (no API key); a second HTTP server on
another port of the same host serves the attacker's page: the same *site* as the service to
the browser (ports do not count), another *origin*. Its script sends what any page may send
without a CORS preflight: ``no-cors`` fetches (a ``text/plain`` plan, bodies with no content
type at all, which FastAPI reads as JSON), and form POSTs (multipart, urlencoded) into a
hidden frame. The test then looks at the service's store and the arm: nothing changed. The
dashboard on the service's own origin, in the same browser, still submits a plan.
"""

from __future__ import annotations

import html
import http.server
import json
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from playwright.sync_api import expect

from .browser import needs_chromium, open_page
from .support import PLANS, TWO_BRICKS, Running, submit, wait_state

pytestmark = [needs_chromium, pytest.mark.timeout(240)]

JOG = {"dx_mm": 5.0, "dy_mm": 5.0}
ATTACK_TIMEOUT_MS = 60_000

# {target} (the service's URL), {plan} (a JSON string), {jobs} (a JSON list of job ids)
ATTACK_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>cute bricks</title></head><body>
<form id="multipart" method="post" enctype="multipart/form-data" target="sink-a"
      action="{target}/api/v1/jobs"><textarea name="file">{plan_html}</textarea></form>
<form id="urlencoded" method="post" target="sink-b" action="{target}/api/v1/jobs/{first}/cancel">
  <input name="x" value="1"></form>
<iframe name="sink-a"></iframe><iframe name="sink-b"></iframe>
<script>
const target = {target_js};
const plan = {plan};
const jobs = {jobs};
function shoot(path, init) {{
  return fetch(target + path, {{mode: "no-cors", method: "POST", ...init}})
    .then(() => "sent", (e) => "error: " + e);
}}
function post(formId, frame) {{
  return new Promise((done) => {{
    document.querySelector(`iframe[name=${{frame}}]`).addEventListener("load", () => done("sent"));
    document.getElementById(formId).submit();
  }});
}}
async function attack() {{
  const shots = [
    shoot("/api/v1/jobs", {{headers: {{"Content-Type": "text/plain"}}, body: plan}}),
    shoot("/api/v1/jobs", {{body: new Blob([plan])}}),
    shoot("/api/v1/plans/validate", {{headers: {{"Content-Type": "text/plain"}}, body: plan}}),
    shoot("/api/v1/cell/jog", {{body: new Blob([JSON.stringify({jog})])}}),
    shoot("/api/v1/cell/jog", {{headers: {{"Content-Type": "text/plain"}},
                                body: JSON.stringify({jog})}}),
  ];
  for (const id of jobs) {{
    for (const verb of ["pause", "resume", "cancel"]) {{
      shots.push(shoot(`/api/v1/jobs/${{id}}/${{verb}}`, {{}}));
    }}
  }}
  const results = await Promise.all(shots);
  results.push(await post("multipart", "sink-a"));
  if (jobs.length) results.push(await post("urlencoded", "sink-b"));
  window.results = results;
  document.title = "done";
}}
attack();
</script></body></html>
"""


@contextmanager
def attacker_site(pages: dict[str, str]) -> Iterator[str]:
    """An HTTP server on 127.0.0.1 (an ephemeral port) serving ``pages`` by path; its URL."""

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = pages.get(self.path.split("?", 1)[0])
            if body is None:
                self.send_error(404)
                return
            data = body.encode()
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, name="attacker-site", daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)


def attack_page(target: str, plan: str, jobs: list[str]) -> str:
    return ATTACK_PAGE.format(
        target=html.escape(target), target_js=json.dumps(target), plan=json.dumps(plan),
        plan_html=html.escape(plan), jobs=json.dumps(jobs), first=jobs[0] if jobs else "none",
        jog=json.dumps(JOG),
    )  # fmt: skip


def run_attack(open_tab: Callable[[str], Any], url: str) -> list[str]:
    """Open the attacker's page at ``url`` and wait until its script has sent everything."""
    page = open_tab(url)
    page.wait_for_function("document.title === 'done'", timeout=ATTACK_TIMEOUT_MS)
    results: list[str] = page.evaluate("window.results")
    page.close()
    return results


def job_states(running: Running) -> dict[str, str]:
    items = running.client.get("/api/v1/jobs", params={"limit": 100}).json()["items"]
    return {j["id"]: j["state"] for j in items}


def last_seqs(running: Running, ids: list[str]) -> dict[str, int]:
    return {i: running.state.store.last_seq(i) for i in ids}


def test_a_page_of_another_origin_cannot_submit_cancel_or_jog(server: Running) -> None:
    c = server.client
    pose = c.get("/api/v1/cell").json()["tcp_pose"]
    assert pose is not None
    pages: dict[str, str] = {"/idle": attack_page(server.url, TWO_BRICKS, [])}
    with attacker_site(pages) as site, open_page(server.url + "/") as dashboard:
        assert site.split(":")[-1] != server.url.split(":")[-1]
        context = dashboard.page.context

        def open_tab(url: str) -> Any:
            tab = context.new_page()
            tab.goto(url)
            return tab

        # an idle cell: the page submits plans (text/plain, no type, a multipart form) and
        # jogs (a JSON body without a content type: FastAPI would read it)
        results = run_attack(open_tab, site + "/idle")
        assert all(r == "sent" for r in results), results  # the requests went out
        assert job_states(server) == {}
        assert c.get("/api/v1/cell").json()["tcp_pose"] == pose

        # a paused job holding the cell and one queued behind it: the page pauses, resumes
        # and cancels both (no body at all) and cancels by a form POST
        paused = submit(c, (PLANS / "tower.yaml").read_text())["id"]
        wait_state(c, paused, {"running"})
        assert c.post(f"/api/v1/jobs/{paused}/pause").status_code == 200
        wait_state(c, paused, {"paused"})
        queued = submit(c, TWO_BRICKS)["id"]
        before = last_seqs(server, [paused, queued])
        pages["/jobs"] = attack_page(server.url, TWO_BRICKS, [paused, queued])
        results = run_attack(open_tab, site + "/jobs")
        assert all(r == "sent" for r in results), results
        assert job_states(server) == {paused: "paused", queued: "queued"}
        assert last_seqs(server, [paused, queued]) == before

        # the dashboard, on the service's own origin in the same browser, still submits
        page = dashboard.page
        page.get_by_label("Plan (YAML)").fill(TWO_BRICKS)
        page.get_by_role("button", name="Submit", exact=True).click()
        expect(page.get_by_test_id("plan-result")).to_contain_text("Submitted: job")
        states = job_states(server)
        assert len(states) == 3
        assert sorted(states.values()) == ["paused", "queued", "queued"]
        assert dashboard.errors == []
    for job_id, state in job_states(server).items():  # a quick stop: nothing left to run
        if state in ("paused", "queued"):
            assert c.post(f"/api/v1/jobs/{job_id}/cancel").status_code == 200


FRAMING_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>win a brick</title></head><body>
<iframe id="f" src="{target}/" width="800" height="600"></iframe>
</body></html>
"""


def test_another_site_cannot_frame_the_dashboard(server: Running) -> None:
    """``X-Frame-Options: DENY`` and ``frame-ancestors 'none'``: Chromium shows nothing of
    the dashboard in a frame of another origin (the disguised-click attack has no target)."""
    pages = {"/frame": FRAMING_PAGE.format(target=html.escape(server.url))}
    with attacker_site(pages) as site, open_page(site + "/frame") as tab:
        page = tab.page
        page.wait_for_load_state("load")
        frame = page.frame_locator("#f")
        expect(frame.get_by_label("Plan (YAML)")).to_have_count(0)
        framed = [f for f in page.frames if f.url.startswith(server.url)]
        for f in framed:  # a refused frame is an error page, not the dashboard
            assert f.evaluate("document.querySelector('main, form, textarea')") is None
    with open_page(server.url + "/") as own:  # on its own origin it runs, under its CSP
        expect(own.page.get_by_label("Plan (YAML)")).to_be_visible()
        assert own.errors == []

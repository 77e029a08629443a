"""``/docs`` offline: Swagger UI served by the service itself (``static/vendor/swagger-ui/``)
with its start-up in a file, under the service's one Content-Security-Policy. Chromium is
cut off from every other host: the page must still list the API's operations, with no
CSP refusal and no request leaving the service."""

from __future__ import annotations

from urllib.parse import urlsplit

from playwright.sync_api import Route

from .browser import needs_chromium, open_page
from .support import Running


def test_the_docs_page_holds_nothing_from_elsewhere(server: Running) -> None:
    r = server.client.get("/docs")
    assert r.status_code == 200
    assert "http" not in r.text  # every URL on it is the service's own
    assert "<script>" not in r.text  # no inline script: the strict CSP stands
    assert "unsafe" not in r.headers["content-security-policy"]
    assert "script-src 'self';" in r.headers["content-security-policy"]
    for path in ("/vendor/swagger-ui/swagger-ui-bundle.js", "/vendor/swagger-ui/swagger-ui.css"):
        assert server.client.get(path).status_code == 200, path
    assert server.client.get("/redoc").status_code == 404  # ReDoc would come from a CDN


@needs_chromium
def test_the_docs_page_works_offline_under_the_csp(server: Running) -> None:
    own = urlsplit(server.url).netloc
    elsewhere: list[str] = []

    def offline(route: Route) -> None:
        if urlsplit(route.request.url).netloc == own:
            route.continue_()
        else:
            elsewhere.append(route.request.url)
            route.abort("internetdisconnected")

    with open_page("about:blank") as d:
        page = d.page
        page.route("**/*", offline)
        page.goto(server.url + "/docs")
        page.locator(".opblock").first.wait_for()
        operations = page.locator(".opblock").count()
        title = page.locator(".info .title").inner_text()
        page.locator(
            ".opblock-summary-path", has_text="/api/v1/jobs/{job_id}/timelapse"
        ).first.click()
        page.get_by_text("A finished job's video (WebM)").first.wait_for()
        assert d.errors == []
    assert elsewhere == []
    assert "eif-exec" in title
    assert operations >= 30  # every route of the API is listed

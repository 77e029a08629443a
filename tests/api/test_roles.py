"""Roles (issue 30 item 4): every route of the app, walked from ``app.routes`` (a route
with no rule here fails), asked with no key, a viewer's, an operator's and an admin's,
with ``protect_reads`` on and off; the read cookie; the audit log naming the key."""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from typing import Literal

import httpx
import pytest
from starlette.routing import BaseRoute, Mount

from api.app import create_app
from api.settings import Settings

from .support import TWO_BRICKS, YAML, Running, wait_state

Rule = Literal["public", "viewer", "key", "operator", "admin"]
"""``viewer``: a viewer's key with protect_reads, open without; ``key``: any valid key."""
VIEWER, OPERATOR, ADMIN = "v" * 24, "o" * 24, "a" * 24
KEYS = [
    {"name": "eve", "key": VIEWER, "role": "viewer"},
    {"name": "olga", "key": OPERATOR, "role": "operator"},
    {"name": "ada", "key": ADMIN, "role": "admin"},
]
WHO: dict[str, str | None] = {"none": None, "viewer": VIEWER, "operator": OPERATOR, "admin": ADMIN}
RANK = {"none": -1, "viewer": 0, "operator": 1, "admin": 2}

RULES: dict[tuple[str, str], Rule] = {
    # the service's own pages and probes: open (the dashboard must load to ask for a key)
    ("GET", "/openapi.json"): "public",
    ("GET", "/docs"): "public",
    ("GET", "/healthz"): "public",
    ("GET", "/readyz"): "public",
    ("GET", "/"): "public",  # the dashboard's files (the static mount)
    ("DELETE", "/api/v1/session"): "public",  # forgets a cookie, nothing else
    # reads: a viewer's key with protect_reads
    ("GET", "/metrics"): "viewer",
    ("GET", "/api/v1/jobs"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/steps"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/program"): "viewer",
    ("GET", "/api/v1/queue"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/events"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/recording.mcap"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/timelapse"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/stock-sheet"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/calibration"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/timing"): "viewer",
    ("GET", "/api/v1/jobs/{job_id}/defects"): "viewer",
    ("GET", "/api/v1/defects"): "viewer",
    ("GET", "/api/v1/defects/{defect_id}/frame.jpg"): "viewer",
    ("GET", "/api/v1/cells"): "viewer",
    ("GET", "/api/v1/cell"): "viewer",
    ("GET", "/api/v1/cell/camera.jpg"): "viewer",
    ("GET", "/api/v1/cell/camera.mjpg"): "viewer",
    ("PUT", "/api/v1/session"): "key",  # any valid key becomes the read cookie
    # state changes: an operator's
    ("POST", "/api/v1/jobs"): "operator",
    ("DELETE", "/api/v1/jobs/{job_id}"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/pause"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/resume"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/cancel"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/rerun"): "operator",
    ("PUT", "/api/v1/queue/{job_id}"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/stock-sheet/confirm"): "operator",
    ("POST", "/api/v1/jobs/{job_id}/calibration/apply"): "operator",
    ("POST", "/api/v1/cell/jog"): "operator",
    ("POST", "/api/v1/cell/recover"): "operator",
    ("POST", "/api/v1/plans/validate"): "operator",
    # who did what, and the notifications: an admin's
    ("GET", "/api/v1/audit"): "admin",
    ("GET", "/api/v1/webhooks/deliveries"): "admin",
}


def walk(routes: list[BaseRoute], prefix: str = "") -> Iterator[tuple[str, BaseRoute]]:
    """Every route of the app, into FastAPI's included routers."""
    for route in routes:
        original = getattr(route, "original_router", None)
        if original is not None:
            yield from walk(original.routes, prefix + route.include_context.prefix)  # type: ignore[attr-defined]
        else:
            yield prefix, route


def app_routes() -> list[tuple[str, str]]:
    out = []
    for prefix, route in walk(create_app(Settings()).routes):
        if isinstance(route, Mount):
            out.append(("GET", prefix + (route.path or "/")))
            continue
        path = prefix + str(getattr(route, "path", ""))
        for method in sorted(getattr(route, "methods", None) or ()):
            if method != "HEAD":
                out.append((method, path))
    return out


def test_every_route_has_a_rule() -> None:
    """A new route fails here until it is given its rule above (and the service one)."""
    routes = app_routes()
    missing = [r for r in routes if r not in RULES]
    assert not missing, f"routes without a role rule in tests/api/test_roles.py: {missing}"
    stale = [r for r in RULES if r not in routes]
    assert not stale, f"rules for routes that are gone: {stale}"


def concrete(path: str) -> str:
    return re.sub(r"\{[a-z_]+\}", "0000000000000000", path)


def ask(client: httpx.Client, method: str, path: str, key: str | None) -> int:
    headers = {"X-API-Key": key} if key else {}
    body = b"{}" if method in ("POST", "PUT") else None
    if body is not None:
        headers["Content-Type"] = "application/json"
    with client.stream(method, concrete(path), headers=headers, content=body) as r:
        return r.status_code  # a stream (the camera's, events) closed without reading it


def allowed(rule: Rule, who: str, protect_reads: bool) -> bool:
    if rule == "public" or (rule == "viewer" and not protect_reads):
        return True
    return RANK[who] >= RANK["viewer" if rule == "key" else rule]


@pytest.mark.parametrize("protect_reads", [True, False])
def test_the_role_matrix_over_every_route(
    make_server: Callable[..., Running], protect_reads: bool
) -> None:
    running = make_server(api_keys=KEYS, protect_reads=protect_reads)
    wrong: list[str] = []
    for method, path in app_routes():
        rule = RULES[(method, path)]
        for who, key in WHO.items():
            status = ask(running.client, method, path, key)
            ok = allowed(rule, who, protect_reads)
            expected = "not 401/403" if ok else ("401" if key is None else "403")
            if (ok and status in (401, 403)) or (not ok and str(status) != expected):
                wrong.append(f"{method} {path} as {who}: {status}, expected {expected}")
    assert not wrong, "\n".join(wrong)
    # a wrong key is refused where a key counts, whatever role it claims
    assert ask(running.client, "POST", "/api/v1/jobs/{job_id}/pause", "x" * 24) == 403
    assert ask(running.client, "GET", "/api/v1/audit", "x" * 24) == 403


def test_a_viewer_reads_but_cannot_drive_and_the_audit_log_names_the_keys(
    make_server: Callable[..., Running],
) -> None:
    running = make_server(api_keys=KEYS, protect_reads=True)
    c = running.client
    r = c.post("/api/v1/jobs", content=TWO_BRICKS, headers={**YAML, "X-API-Key": VIEWER})
    assert r.status_code == 403
    assert r.json()["detail"] == "the key 'eve' is a viewer's: this needs operator"
    r = c.post("/api/v1/jobs", content=TWO_BRICKS, headers={**YAML, "X-API-Key": OPERATOR})
    assert r.status_code == 201, r.text
    job = r.json()["id"]
    assert c.get(f"/api/v1/jobs/{job}").status_code == 401
    wait_state(running.new_client(headers={"X-API-Key": VIEWER}), job, {"completed"})
    assert c.delete(f"/api/v1/jobs/{job}", headers={"X-API-Key": ADMIN}).status_code == 204
    assert c.post("/api/v1/cell/jog", json={"dx_mm": 1}).status_code == 401

    log = c.get("/api/v1/audit", headers={"X-API-Key": ADMIN})
    assert log.status_code == 200, log.text
    entries = [
        (e["key"], e["role"], e["method"], e["path"], e["status"]) for e in log.json()["items"]
    ]
    assert entries == [
        (None, "none", "POST", "/api/v1/cell/jog", 401),
        ("ada", "admin", "DELETE", f"/api/v1/jobs/{job}", 204),
        ("olga", "operator", "POST", "/api/v1/jobs", 201),
        ("eve", "viewer", "POST", "/api/v1/jobs", 403),
    ]
    assert all(e["client"] == "127.0.0.1" for e in log.json()["items"])
    assert c.get("/api/v1/audit", headers={"X-API-Key": OPERATOR}).status_code == 403


def test_the_read_cookie_opens_reads_only(make_server: Callable[..., Running]) -> None:
    running = make_server(api_keys=KEYS, protect_reads=True)
    browser = running.new_client()
    assert browser.get("/api/v1/queue").status_code == 401
    assert browser.put("/api/v1/session", headers={"X-API-Key": "nope"}).status_code == 403
    r = browser.put("/api/v1/session", headers={"X-API-Key": OPERATOR})
    assert r.status_code == 204
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie
    assert "SameSite=strict" in cookie or "samesite=strict" in cookie.lower()
    assert browser.get("/api/v1/queue").status_code == 200  # the cookie, no header
    with browser.stream("GET", "/api/v1/cell/camera.mjpg") as stream:  # an <img>'s read
        assert stream.status_code == 200
    # a state change never counts the cookie: the header is needed (no CSRF by cookie)
    assert browser.post("/api/v1/cell/jog", json={"dx_mm": 0.5}).status_code == 401
    assert browser.delete("/api/v1/session").status_code == 204
    assert browser.get("/api/v1/queue").status_code == 401


def test_keys_given_as_bare_strings_are_operators(make_server: Callable[..., Running]) -> None:
    running = make_server(api_keys=["k" * 20])
    c = running.client
    assert c.get("/api/v1/queue").status_code == 200  # reads open without protect_reads
    r = c.post("/api/v1/cell/jog", json={"dx_mm": 0.5}, headers={"X-API-Key": "k" * 20})
    assert r.status_code not in (401, 403)
    assert c.get("/api/v1/audit", headers={"X-API-Key": "k" * 20}).status_code == 403
    (entry,) = running.state.store.audit()
    assert entry.key_name is not None
    assert entry.key_name.startswith("operator-")  # named by its hash, never the key
    assert "k" * 20 not in entry.key_name


def test_a_state_change_is_in_the_audit_log_once_its_answer_is_in(
    make_server: Callable[..., Running], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The entry is stored before the answer's last byte: a store slow to write it delays
    the answer, never the entry (read-your-writes for an admin's script)."""
    running = make_server(api_keys=KEYS, protect_reads=True)
    store = running.state.store
    add_audit = store.add_audit

    def slow(record: object) -> None:
        time.sleep(0.3)
        add_audit(record)  # type: ignore[arg-type]

    monkeypatch.setattr(store, "add_audit", slow)
    c = running.client
    assert c.post("/api/v1/cell/jog", json={"dx_mm": 1}).status_code == 401
    log = c.get("/api/v1/audit", headers={"X-API-Key": ADMIN}).json()["items"]
    assert [(e["method"], e["path"], e["status"]) for e in log] == [
        ("POST", "/api/v1/cell/jog", 401)
    ]

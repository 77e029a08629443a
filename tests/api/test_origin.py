"""The service answers only to its own hosts, and changes state only for its own origin:
``Host`` (400, DNS rebinding), ``Origin`` and ``Sec-Fetch-Site`` (403) on every POST, PUT,
PATCH and DELETE; the rules themselves (``api.origin``) and their settings."""

from __future__ import annotations

import re
from collections.abc import Callable
from urllib.parse import urlsplit

import pytest

from api.origin import (
    CrossOriginError,
    HostNotAllowedError,
    SameOriginPolicy,
    parse_origin,
    split_host,
)
from api.settings import load_settings
from eif_exec.core.errors import ConfigError

from .support import PLANS, TWO_BRICKS, YAML, Running, submit, wait_state

EVIL = "http://evil.example"
TEXT = {"content-type": "text/plain"}


def _port(running: Running) -> int:
    port = urlsplit(running.url).port
    assert port is not None
    return port


def test_a_state_change_from_another_origin_is_refused(server: Running) -> None:
    c = server.client
    other = f"http://127.0.0.1:{_port(server) + 1}"  # another port: the same site
    plan = TWO_BRICKS.encode()
    refused = [
        c.post("/api/v1/jobs", content=plan, headers={**TEXT, "origin": EVIL}),
        c.post("/api/v1/jobs", content=plan, headers={**YAML, "origin": EVIL}),
        c.post("/api/v1/jobs", files={"file": ("p.yaml", plan)}, headers={"origin": other}),
        c.post("/api/v1/jobs", content=plan, headers={**YAML, "origin": "null"}),
        c.post("/api/v1/jobs", content=plan, headers={**YAML, "sec-fetch-site": "cross-site"}),
        c.post(
            "/api/v1/jobs",
            content=plan,
            headers={**YAML, "origin": other, "sec-fetch-site": "same-site"},
        ),
        c.post("/api/v1/plans/validate", content=plan, headers={**YAML, "origin": EVIL}),
    ]
    for r in refused:
        assert r.status_code == 403, r.text
        assert r.json()["detail"].startswith("refused: POST")
    assert "another origin (http://evil.example)" in refused[0].json()["detail"]
    assert server.url in refused[0].json()["detail"]  # the service's own origin
    assert c.get("/api/v1/jobs").json()["total"] == 0

    # the arm: a JSON body without a content type is what FastAPI reads as JSON
    pose = c.get("/api/v1/cell").json()["tcp_pose"]
    r = c.post("/api/v1/cell/jog", content=b'{"dx_mm": 5}', headers={"origin": EVIL})
    assert r.status_code == 403
    assert c.get("/api/v1/cell").json()["tcp_pose"] == pose

    # a running job and a queued one: no verb of another origin reaches them
    running = submit(c, (PLANS / "tower.yaml").read_text())["id"]
    queued = submit(c, TWO_BRICKS)["id"]
    wait_state(c, running, {"running"})
    seqs = {queued: server.state.store.last_seq(queued)}
    for method, path in [
        ("POST", f"/api/v1/jobs/{running}/pause"),
        ("POST", f"/api/v1/jobs/{running}/cancel"),
        ("POST", f"/api/v1/jobs/{queued}/cancel"),
        ("DELETE", f"/api/v1/jobs/{queued}"),
        ("PUT", f"/api/v1/queue/{queued}"),
        ("PATCH", f"/api/v1/jobs/{queued}"),
    ]:
        r = c.request(method, path, json={"position": 0}, headers={"origin": EVIL})
        assert r.status_code == 403, (method, path, r.text)
        assert r.json()["detail"].startswith(f"refused: {method} from another origin")
    assert c.get(f"/api/v1/jobs/{queued}").json()["state"] == "queued"
    assert server.state.store.last_seq(queued) == seqs[queued]
    assert c.post(f"/api/v1/jobs/{running}/cancel").status_code == 200  # no Origin: curl
    assert wait_state(c, running, {"cancelled", "completed", "failed"})["state"] == "cancelled"
    assert c.post(f"/api/v1/jobs/{queued}/cancel").status_code == 200
    metrics = c.get("/metrics").text
    assert 'route="unmatched",status="403"' in metrics  # refused requests are counted

    # reads are not state changes: another origin's page cannot read the answer anyway
    assert c.get("/api/v1/jobs", headers={"origin": EVIL}).status_code == 200


def test_the_service_s_own_origin_and_allowed_origins_change_state(
    make_server: Callable[..., Running],
) -> None:
    first = make_server()
    c, port = first.client, _port(first)
    validate = "/api/v1/plans/validate"
    plan = TWO_BRICKS.encode()
    own = {"origin": first.url, "sec-fetch-site": "same-origin"}
    assert c.post(validate, content=plan, headers={**YAML, **own}).status_code == 200
    by_name = {"origin": f"http://localhost:{port}", "host": f"localhost:{port}"}
    assert c.post(validate, content=plan, headers={**YAML, **by_name}).status_code == 200
    assert c.post(validate, content=plan, headers={**YAML, "sec-fetch-site": "none"}).is_success
    assert c.post(validate, content=plan, headers=YAML).status_code == 200  # curl, scripts
    # the same host on the scheme the service does not speak is another origin
    https = {"origin": f"https://127.0.0.1:{port}"}
    assert c.post(validate, content=plan, headers={**YAML, **https}).status_code == 403
    first.close()

    dash = "https://dash.lab.example"
    second = make_server(allowed_origins=[dash, "http://127.0.0.1:9"])
    c = second.client
    for origin in (dash, f"{dash}:443", "http://127.0.0.1:9"):
        headers = {**YAML, "origin": origin, "sec-fetch-site": "cross-site"}
        assert c.post(validate, content=plan, headers=headers).status_code == 200, origin
    assert c.post(validate, content=plan, headers={**YAML, "origin": EVIL}).status_code == 403


def test_only_the_service_s_hosts_are_served(make_server: Callable[..., Running]) -> None:
    first = make_server()
    c, port = first.client, _port(first)
    for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1:{port + 1}", "localhost."):
        for method, path in [("GET", "/api/v1/jobs"), ("GET", "/"), ("POST", "/api/v1/jobs")]:
            r = c.request(method, path, content=TWO_BRICKS.encode(), headers={**YAML, "host": host})
            assert r.status_code == 400, (host, path, r.text)
            assert "allowed_hosts" in r.json()["detail"]
    assert c.get("/api/v1/jobs").json()["total"] == 0
    for host in (f"localhost:{port}", "localhost", "127.0.0.1", f"[::1]:{port}", "LOCALHOST"):
        assert c.get("/api/v1/jobs", headers={"host": host}).status_code == 200, host
    first.close()

    second = make_server(allowed_hosts=["eif.lab.example", "panel.example:8443"])
    c, port = second.client, _port(second)
    for host in (f"eif.lab.example:{port}", "eif.lab.example", "panel.example:8443"):
        assert c.get("/healthz", headers={"host": host}).status_code == 200, host
    for host in ("evil.example", "panel.example", "eif.lab.example:1"):
        assert c.get("/healthz", headers={"host": host}).status_code == 400, host
    second.close()

    third = make_server(allowed_hosts=["*"])
    assert third.client.get("/healthz", headers={"host": "evil.example"}).status_code == 200


def test_the_rules() -> None:
    assert split_host("LocalHost:8000") == ("localhost", 8000)
    assert split_host("[::1]") == ("[::1]", None)
    for bad in ("a:b", "a:0", "a:99999", "[::1", "[::1]x", "::1", "a/b", "u@h", ""):
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            split_host(bad)
    assert parse_origin("http://127.0.0.1:8000") == ("http", "127.0.0.1", 8000)
    assert parse_origin("HTTPS://Dash.Example/") == ("https", "dash.example", 443)
    for bad in ("null", "ftp://x", "http://x/path", "http://u@x", "http://x?q", "x"):
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            parse_origin(bad)

    # a wildcard bind: the address the connection arrived at is the service's own
    policy = SameOriginPolicy.build("0.0.0.0")
    local = ("192.168.1.20", 8000)
    assert policy.check_host("192.168.1.20:8000", local) == ("192.168.1.20", 8000)
    assert policy.check_host("localhost:8000", local) == ("localhost", 8000)
    with pytest.raises(HostNotAllowedError):
        policy.check_host("0.0.0.0:8000", local)
    with pytest.raises(HostNotAllowedError):
        policy.check_host(None, local)
    v6 = SameOriginPolicy.build("::1")
    assert v6.check_host("[::1]:8000", ("::1", 8000)) == ("[::1]", 8000)

    host = ("192.168.1.20", 8000)
    policy.check_origin("POST", "http", host, {"origin": "http://192.168.1.20:8000"})
    policy.check_origin("GET", "http", host, {"origin": EVIL, "sec-fetch-site": "cross-site"})
    policy.check_origin("OPTIONS", "http", host, {"origin": EVIL})
    for headers in (
        {"origin": EVIL},
        {"origin": "http://192.168.1.20:8001"},
        {"sec-fetch-site": "cross-site"},
        {"sec-fetch-site": "Same-Site"},
        {"origin": "http://192.168.1.20:8000", "sec-fetch-site": "cross-site"},
    ):
        with pytest.raises(CrossOriginError):
            policy.check_origin("delete", "http", host, headers)
    default_port = SameOriginPolicy.build("eif.lab", allowed_hosts=["eif.lab"])
    default_port.check_origin("PUT", "https", ("eif.lab", None), {"origin": "https://eif.lab"})


def test_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("EIF_ALLOWED_HOSTS", "eif.lab.example, panel:8443")
    monkeypatch.setenv("EIF_ALLOWED_ORIGINS", "https://dash.example")
    s = load_settings()
    assert s.allowed_hosts == ["eif.lab.example", "panel:8443"]
    assert s.allowed_origins == ["https://dash.example"]
    monkeypatch.setenv("EIF_ALLOWED_ORIGINS", "dash.example")
    with pytest.raises(ConfigError, match="EIF_ALLOWED_ORIGINS"):
        load_settings()
    monkeypatch.delenv("EIF_ALLOWED_ORIGINS")
    monkeypatch.setenv("EIF_ALLOWED_HOSTS", "a:b")
    with pytest.raises(ConfigError, match="EIF_ALLOWED_HOSTS"):
        load_settings()


def test_the_dashboard_s_own_requests_pass(server: Running) -> None:
    """What the dashboard's fetches carry (Chromium, same origin): served."""
    c = server.client
    browser = {"origin": server.url, "sec-fetch-site": "same-origin", "sec-fetch-mode": "cors"}
    job = c.post("/api/v1/jobs", content=TWO_BRICKS.encode(), headers={**YAML, **browser})
    assert job.status_code == 201, job.text
    r = c.post(f"/api/v1/jobs/{job.json()['id']}/cancel", headers=browser)
    assert r.status_code == 200, r.text

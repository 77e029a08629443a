"""API keys on mutating calls, the loopback-only bind without keys, settings sources."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import pytest

from api.server import BindRefusedError, check_bind, is_loopback
from api.settings import Settings, load_settings
from eif_exec.app.cli import main

from .support import TWO_BRICKS, YAML, Running


def test_api_keys_guard_mutating_calls(make_server: Callable[..., Running]) -> None:
    running = make_server(api_keys=["s3cret", "other"])
    c = running.client
    assert c.get("/api/v1/jobs").status_code == 200  # reads need no key
    assert c.get("/api/v1/cell").status_code == 200
    for method, path in [
        ("POST", "/api/v1/jobs"),
        ("POST", "/api/v1/plans/validate"),
        ("POST", "/api/v1/jobs/x/cancel"),
        ("PUT", "/api/v1/queue/x"),
        ("DELETE", "/api/v1/jobs/x"),
        ("POST", "/api/v1/cell/jog"),
    ]:
        assert c.request(method, path, content=b"{}").status_code == 401, path
        wrong = c.request(method, path, content=b"{}", headers={"X-API-Key": "guess"})
        assert wrong.status_code == 403, path
    r = c.post("/api/v1/jobs", content=TWO_BRICKS.encode(), headers={**YAML, "X-API-Key": "other"})
    assert r.status_code == 201
    job_id = r.json()["id"]
    r = c.post(f"/api/v1/jobs/{job_id}/cancel", headers={"X-API-Key": "s3cret"})
    assert r.status_code == 200


def test_bind_rule() -> None:
    assert is_loopback("127.0.0.1")
    assert is_loopback("::1")
    assert is_loopback("localhost")
    assert not is_loopback("0.0.0.0")
    assert not is_loopback("192.168.1.20")
    assert not is_loopback("cell.example.org")
    check_bind(Settings(host="127.0.0.1"))
    check_bind(Settings(host="0.0.0.0", api_keys=["k"]))
    with pytest.raises(BindRefusedError, match="EIF_API_KEYS"):
        check_bind(Settings(host="0.0.0.0"))


def test_serve_refuses_a_public_address_without_keys(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("EIF_API_KEYS", raising=False)
    status = main(["serve", "--sim", "--host", "0.0.0.0", "--data", str(tmp_path)], io.StringIO())
    assert status == 2
    assert "refusing to listen on 0.0.0.0" in capsys.readouterr().err


def test_settings_sources(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    config = tmp_path / "eif.yaml"
    config.write_text("port: 9000\nhost: 0.0.0.0\nmax_body_bytes: 4096\n", encoding="utf-8")
    monkeypatch.setenv("EIF_API_KEYS", "a, b ,c")
    monkeypatch.setenv("EIF_PORT", "9100")
    s = load_settings(config, data_dir=tmp_path / "d", port=None)
    assert [(k.key, k.role) for k in s.api_keys] == [(k, "operator") for k in "abc"]
    assert s.port == 9100  # the environment over the file
    assert s.host == "0.0.0.0"  # the file over the default
    assert s.max_body_bytes == 4096
    assert s.data_dir == tmp_path / "d"
    assert load_settings(config, port=9200).port == 9200  # the command line over both
    config.write_text("- not a mapping\n", encoding="utf-8")
    with pytest.raises(Exception, match="mapping"):
        load_settings(config)


def test_every_response_carries_the_browser_hardening_headers(
    make_server: Callable[..., Running],
) -> None:
    """On pages, API answers, errors and refusals alike."""
    c = make_server().client
    responses = [
        c.get("/"),
        c.get("/js/main.js"),
        c.get("/api/v1/jobs"),
        c.get("/api/v1/jobs/nope"),  # 404
        c.get("/healthz", headers={"host": "evil.example"}),  # 400 before routing
        c.post("/api/v1/jobs", content=b"x", headers={"origin": "http://evil.example"}),  # 403
        c.get("/docs"),
    ]
    assert [r.status_code for r in responses] == [200, 200, 200, 404, 400, 403, 200]
    for r in responses:
        assert r.headers["x-frame-options"] == "DENY", r.url
        assert r.headers["x-content-type-options"] == "nosniff", r.url
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp, r.url
        assert "object-src 'none'" in csp, r.url
    dashboard_csp = responses[0].headers["content-security-policy"]
    assert "script-src 'self';" in dashboard_csp
    assert "unsafe" not in dashboard_csp

"""What the API refuses: bodies too large (413), other content types (415, text/plain
too), invalid plans (422 with file, line and column), unknown ids (404); and every body
format it reads."""

from __future__ import annotations

from collections.abc import Iterator

from .support import TWO_BRICKS, Running

VALIDATE = "/api/v1/plans/validate"
LAB = '{"1": {"x": 5, "y": 5, "z": 1, "brick_id": 2, "ori": 0}}'
BRICKGPT = "2x4 (5,5,0)\n2x4 (5,5,1)\n"
LDRAW = "1 4 100 -24 100 1 0 0 0 1 0 0 0 1 3001.dat\n"
JSON_PLAN = '{"version": 1, "name": "j", "bricks": [{"type": "2x4", "at": [6, 5, 1]}]}'
TYPO = """\
version: 1
name: typo
bricks:
  - {type: 2x4, at: [6, 5, 1]}
  - {typ: 2x4, at: [5, 6, 2]}
"""


def test_body_formats(server: Running) -> None:
    c = server.client
    cases = [
        ({"content-type": "application/json"}, LAB, 1),
        ({"content-type": "text/yaml"}, TWO_BRICKS, 2),
        ({"content-type": "application/x-yaml; charset=utf-8"}, TWO_BRICKS, 2),
        ({"content-type": "application/json"}, JSON_PLAN, 1),  # a plan, not a lab task
    ]
    for headers, text, bricks in cases:
        r = c.post(VALIDATE, content=text.encode(), headers=headers)
        assert r.status_code == 200, (text, r.text)
        assert r.json()["bricks"] == bricks
    uploads = [("chair.txt", BRICKGPT, 2), ("chair", BRICKGPT, 2), ("task.json", LAB, 1)]
    for name, text, bricks in [*uploads, ("m", LDRAW, 1)]:  # by extension, else content
        r = c.post(VALIDATE, files={"file": (name, text.encode())})
        assert r.status_code == 200, (name, r.text)
        assert r.json()["bricks"] == bricks
    r = c.post(VALIDATE, files={"file": ("x.bin", BRICKGPT.encode())}, data={"format": "brickgpt"})
    assert r.status_code == 200
    r = c.post(VALIDATE + "?format=ldraw", files={"file": ("../../etc/passwd", LDRAW.encode())})
    assert r.status_code == 200
    job = c.post("/api/v1/jobs", files={"file": ("chair.txt", BRICKGPT.encode())})
    assert job.status_code == 201
    assert job.headers["location"] == f"/api/v1/jobs/{job.json()['id']}"
    assert job.json()["source_format"] == "brickgpt"
    assert c.post(f"/api/v1/jobs/{job.json()['id']}/cancel").status_code == 200


def test_invalid_plans_give_positions(server: Running) -> None:
    c = server.client
    for path in (VALIDATE, "/api/v1/jobs"):
        r = c.post(path, content=TYPO.encode(), headers={"content-type": "application/yaml"})
        assert r.status_code == 422
        body = r.json()
        assert body["detail"] == "invalid plan"
        places = {(e["file"], e["line"], e["column"]): e["message"] for e in body["errors"]}
        assert "unknown key 'typ'" in places["request.yaml", 5, 6]
        assert "missing required key 'type'" in places["request.yaml", 5, 5]
    r = c.post(
        VALIDATE, content=b'{"1": {"x": 0,, }}', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422
    assert r.json()["errors"][0]["line"] == 1
    r = c.post(VALIDATE, content=b"\xff\xfe", headers={"content-type": "application/yaml"})
    assert r.status_code == 422
    include = "version: 1\nbricks:\n  - include: /etc/hosts\n"
    r = c.post(VALIDATE, content=include.encode(), headers={"content-type": "application/yaml"})
    assert r.status_code == 422
    assert "plan library" in r.json()["errors"][0]["message"]
    r = c.post(VALIDATE, files={"other": ("a.yaml", b"x")})
    assert r.status_code == 422
    assert c.get("/api/v1/jobs", params={"limit": 0}).status_code == 422
    assert c.get("/api/v1/jobs", params={"state": "bogus"}).json()["detail"] == "invalid request"
    assert c.get("/api/v1/jobs/nope").status_code == 404
    assert c.get("/api/v1/jobs/nope").json() == {"detail": "no job 'nope'"}
    assert c.get("/api/v1/jobs/nope/events").status_code == 404
    assert c.get("/api/v1/jobs/nope/recording.mcap").status_code == 404
    assert c.get("/api/v1/defects/nope/frame.jpg").status_code == 404


def test_limits_and_content_types(server: Running) -> None:
    c = server.client
    limit = server.state.settings.max_body_bytes
    big = b"#" * (limit + 1)
    r = c.post(VALIDATE, content=big, headers={"content-type": "application/yaml"})
    assert r.status_code == 413

    def chunks() -> Iterator[bytes]:  # no Content-Length: the streamed size counts
        for _ in range(limit // 4096 + 2):
            yield b"#" * 4096

    r = c.post("/api/v1/jobs", content=chunks(), headers={"content-type": "application/yaml"})
    assert r.status_code == 413
    r = c.post(VALIDATE, files={"file": ("big.yaml", big)})
    assert r.status_code == 413
    # text/plain is what any page may send without a preflight: never a plan
    for kind in ("image/png", "application/xml", "", "text/plain", "text/plain; charset=utf-8"):
        for path in (VALIDATE, "/api/v1/jobs"):
            r = c.post(path, content=TWO_BRICKS.encode(), headers={"content-type": kind})
            assert r.status_code == 415, (kind, path)
    assert "application/yaml" in r.json()["detail"]
    assert c.get("/api/v1/jobs").json()["total"] == 0

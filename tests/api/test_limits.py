"""Work bounded before it is done: a plan's expanded size refused from its tree
(``max_bricks``), problem lists capped, the queue's length (``max_queued_jobs``), JSON with
YAML's nesting and number limits, and a plan library whose links cannot lead out of it."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from ..conftest import AMPLIFIER
from .support import PLANS, TWO_BRICKS, YAML, Running, submit, wait_state

VALIDATE = "/api/v1/plans/validate"
JSON = {"content-type": "application/json"}


def test_a_plan_expanding_past_max_bricks_is_refused_naming_the_setting(server: Running) -> None:
    c = server.client
    for path in (VALIDATE, "/api/v1/jobs"):
        r = c.post(path, content=AMPLIFIER.encode(), headers=YAML)
        assert r.status_code == 422, r.text
        (issue,) = r.json()["errors"]
        assert issue["message"] == (
            "the plan expands to 1000000 bricks (repeats multiplied, includes counted): over"
            " the limit of 10000 (setting max_bricks)"
        )
    assert c.get("/api/v1/jobs").json()["total"] == 0


def test_problem_lists_are_capped(server: Running) -> None:
    typos = "version: 1\nbricks:\n" + "".join(
        f"  - {{typ: 2x4, at: [{i % 10}, {i // 10}, 1]}}\n" for i in range(80)
    )
    r = server.client.post(VALIDATE, content=typos.encode(), headers=YAML)
    assert r.status_code == 422
    body = r.json()
    assert body["detail"] == "invalid plan: the first 50 of 160 problems"  # 2 per brick
    assert len(body["errors"]) == 50
    assert body["errors"][0]["line"] == 3


def test_the_queue_is_bounded_by_max_queued_jobs(make_server: Callable[..., Running]) -> None:
    running = make_server(max_queued_jobs=2)
    c = running.client
    first = submit(c, (PLANS / "tower.yaml").read_text())["id"]
    wait_state(c, first, {"running"})
    assert c.post(f"/api/v1/jobs/{first}/pause").status_code == 200
    wait_state(c, first, {"paused"})  # it holds the cell: the next ones wait in the queue
    queued = [submit(c, TWO_BRICKS)["id"] for _ in range(2)]
    r = c.post("/api/v1/jobs", content=TWO_BRICKS.encode(), headers=YAML)
    assert r.status_code == 429, r.text
    assert "max_queued_jobs" in r.json()["detail"]
    assert "holds 2 jobs" in r.json()["detail"]
    for job_id in [*queued, first]:
        assert c.post(f"/api/v1/jobs/{job_id}/cancel").status_code == 200


def test_json_has_the_nesting_and_number_limits_of_yaml(server: Running) -> None:
    c = server.client
    deep = "[" * 30_000 + "]" * 30_000  # within the 64 kB the tests allow
    r = c.post(VALIDATE, content=deep.encode(), headers=JSON)
    assert r.status_code == 422, r.text[:300]
    (issue,) = r.json()["errors"]
    assert (issue["line"], issue["column"]) == (1, 65)
    assert "nests deeper than 64" in issue["message"]
    big = '{"version": 1, "bricks": [{"type": "2x4", "at": [' + "9" * 5000 + ", 5, 1]}]}"
    r = c.post(VALIDATE, content=big.encode(), headers=JSON)
    assert r.status_code == 422, r.text[:300]
    (issue,) = r.json()["errors"]
    assert issue["column"] == 50
    assert "a number of 5000 characters" in issue["message"]


def test_library_links_never_lead_out_of_the_library(
    make_server: Callable[..., Running], tmp_path: Path
) -> None:
    library = tmp_path / "library"
    library.mkdir()
    outside = tmp_path / "secret.yaml"
    outside.write_text("version: 1\nbricks:\n  - {type: 2x4, at: [1, 1, 1]}\n")
    (library / "part.yaml").write_text("version: 1\nbricks:\n  - {type: 2x4, at: [1, 1, 1]}\n")
    os.symlink(outside, library / "evil.yaml")
    os.symlink("part.yaml", library / "alias.yaml")  # a link inside the library is fine
    c = make_server(plan_library=library).client
    for name, status in (("part.yaml", 200), ("alias.yaml", 200), ("evil.yaml", 422)):
        plan = f"version: 1\nbricks:\n  - {{include: {name}}}\n"
        r = c.post(VALIDATE, content=plan.encode(), headers=YAML)
        assert r.status_code == status, (name, r.text)
    assert "not in the service's plan library" in r.text


def test_new_jobs_are_refused_before_the_disk_is_full(make_server: Callable[..., Running]) -> None:
    """A budget above what the disk has free: every submit is a 507 naming the setting, and
    nothing is queued (the check reads the real free space: ``shutil.disk_usage``)."""
    c = make_server(min_free_disk_mb=10**9).client  # a petabyte: more than any disk here
    r = c.post("/api/v1/jobs", content=TWO_BRICKS.encode(), headers=YAML)
    assert r.status_code == 507, r.text
    assert "setting min_free_disk_mb" in r.json()["detail"]
    assert c.get("/api/v1/jobs").json()["total"] == 0
    assert c.post(VALIDATE, content=TWO_BRICKS.encode(), headers=YAML).status_code == 200

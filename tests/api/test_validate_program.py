"""``POST /api/v1/plans/validate?program=true``: the dry run with the compiled program, the same
one a job of the plan gets (``GET /jobs/{id}/program``), for the dashboard's preview."""

from __future__ import annotations

from .support import TWO_BRICKS, YAML, Running, submit


def test_the_dry_run_gives_the_program_a_job_of_the_plan_runs(server: Running) -> None:
    client = server.client
    plain = client.post("/api/v1/plans/validate", content=TWO_BRICKS.encode(), headers=YAML)
    assert plain.status_code == 200, plain.text
    assert plain.json()["program"] is None  # only when asked for
    r = client.post(
        "/api/v1/plans/validate", params={"program": "true"}, content=TWO_BRICKS.encode(),
        headers=YAML,
    )  # fmt: skip
    assert r.status_code == 200, r.text
    program = r.json()["program"]
    assert len(program["steps"]) == r.json()["steps"]
    assert {s["brick"] for s in program["steps"]} == {"b1", "b2"}
    job = submit(client, TWO_BRICKS)
    stored = client.get(f"/api/v1/jobs/{job['id']}/program").json()
    assert program == stored

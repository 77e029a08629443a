"""Fault injection: jobs on ``eif-exec sim serve`` through a seeded proxy that drops, stalls
and corrupts, each interrupted job resumed until it completes; then the three checks of
issue 13: every job ends completed or resumable, no finished step ran twice, no brick was
pressed past the force limit.

For each job: a fresh ``python -m eif_exec sim serve --plan PLAN --presses`` (the world
staged for the plan; ``--presses`` prints each press's peak force, the simulator's truth),
the proxy (``faultproxy.FaultProxy``, on 127.0.0.1) pointed at its five peers (UR
dashboard, primary and RTDE, the tool's Modbus TCP, the HTTP camera), a cell config that
names the proxy's ports, and ``python -m eif_exec run PLAN --cell proxied.yaml --json``;
while the job ends interrupted or paused (exit 3) or the run dies, ``run --resume JOB`` on
the same cell, at most ``--max-resumes`` times. The proxy's schedule
(``faultproxy.schedule(--seed)``) runs only while an executor runs.

The checks read the store (``DATA/eif.sqlite``, read-only: the job's final state, its
``steps`` rows: a step id finished ok more than once is a repeat) and the presses sim serve
printed (a peak over the force limit is a press past the limit; the step it happened in
and the last fault before it are reported). Exit 1 when any check fails.

The force limit is the press force of the cell config the job runs with (``executor.motion
.press_force_n`` of the config ``sim serve`` writes; the larger of it and
``press_force_single_n``) plus ``PRESS_MARGIN`` of it (``--force-margin``): the controller
checks the force every control cycle and then decelerates (``stopl``), so a press peaks a
little past its force (by 1.5 N at 15 N in the simulator's 40 N/mm contact: one 2 ms cycle
at 8 mm/s, 0.6 N, and the stop). ``--force-limit N`` sets the limit outright instead.

    .venv/bin/python benchmarks/bench_faults.py [--jobs 20] [--seed 1] [--time-scale 10]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sqlite3
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml
from faultproxy import FaultProxy, Fired, schedule
from results import write_result

from eif_exec.cell.config import load_cell_config

REPO = Path(__file__).resolve().parents[1]
PEERS = ["dashboard", "primary", "rtde", "modbus", "camera"]
RESUMABLE = ("interrupted", "paused", "running", "queued")
"""States ``eif-exec run --resume`` continues: running (the run died mid-job) and queued (it
stopped before the first step) too."""
ENDED_OK = ("completed", *RESUMABLE)
RUN_TIMEOUT_S = 900.0
ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
PRESS_MARGIN = 0.2
"""How far past the configured press force (a fraction of it) a press may peak: the
overshoot of the last control cycle and the stop, 0.1 of it in the simulator."""


def press_limit_n(cell: Path, margin: float = PRESS_MARGIN) -> float:
    """The configured press force of cell config ``cell`` (the larger of the pair's and the
    single knob's) plus ``margin`` of it, newtons."""
    motion = load_cell_config(cell).executor.motion
    return max(motion.press_force_n, motion.press_force_single_n) * (1.0 + margin)


@dataclass
class JobOutcome:
    index: int
    job_id: str | None = None
    runs: list[tuple[int, str | None]] = field(default_factory=list)  # (exit code, reason)
    state: str = "unknown"
    repeats: dict[str, int] = field(default_factory=dict)
    presses: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    force_limit_n: float = 0.0
    """The press limit of the cell config the job ran with (``press_limit_n``)."""


class Sim:
    """``eif-exec sim serve`` for one job: its ports, and the presses it prints."""

    def __init__(
        self, proc: asyncio.subprocess.Process, first: dict[str, Any], log: IO[bytes]
    ) -> None:
        self.proc, self.first, self.log = proc, first, log
        self.presses: list[dict[str, Any]] = []
        self._reader = asyncio.create_task(self._read())

    @classmethod
    async def start(cls, plan: Path, seed: int, time_scale: float, folder: Path) -> Sim:
        log = open(folder / "sim.log", "ab")  # noqa: SIM115 (closed by stop)
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "eif_exec", "sim", "serve", "--plan", str(plan),
            "--seed", str(seed), "--time-scale", str(time_scale), "--presses",
            "--cell-out", str(folder / "sim-cell.yaml"),
            cwd=REPO, env=ENV, stdout=asyncio.subprocess.PIPE, stderr=log,
        )  # fmt: skip
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), 120.0)
        return cls(proc, json.loads(line), log)

    async def _read(self) -> None:
        assert self.proc.stdout is not None
        while line := await self.proc.stdout.readline():
            self.presses.append(json.loads(line))

    def upstreams(self) -> dict[str, tuple[str, int]]:
        f = self.first
        ports = {"dashboard": f["dashboard"], "primary": f["primary"], "rtde": f["rtde"],
                 "modbus": f["modbus"], "camera": f["camera_http"]}  # fmt: skip
        return {name: ("127.0.0.1", port) for name, port in ports.items()}

    async def stop(self) -> list[dict[str, Any]]:
        """SIGTERM, then every press it printed (the one held at the end included)."""
        if self.proc.returncode is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(self.proc.wait(), 60.0)
        except TimeoutError:
            self.proc.kill()
            await self.proc.wait()
        await self._reader
        self.log.close()
        return self.presses


def proxied_config(sim_config: Path, ports: dict[str, int], out: Path) -> None:
    """The cell config sim serve wrote, with every peer's address the proxy's."""
    data = yaml.safe_load(sim_config.read_text(encoding="utf-8"))
    data["arm"].update(host="127.0.0.1", dashboard_port=ports["dashboard"],
                       primary_port=ports["primary"], rtde_port=ports["rtde"])  # fmt: skip
    data["tool"].update(host="127.0.0.1", port=ports["modbus"])
    data["camera"]["url"] = f"http://127.0.0.1:{ports['camera']}/snapshot.jpg"
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


async def run_cli(args: list[str], log: Path) -> tuple[int, dict[str, Any] | None]:
    """``python -m eif_exec run ARGS --json``: its exit code and its summary (None if it
    printed none: it died)."""
    with open(log, "ab") as err:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "eif_exec", "run", *args, "--json",
            cwd=REPO, env=ENV, stdout=asyncio.subprocess.PIPE, stderr=err,
        )  # fmt: skip
        try:
            out, _ = await asyncio.wait_for(proc.communicate(), RUN_TIMEOUT_S)
        except TimeoutError:
            proc.kill()
            out, _ = await proc.communicate()
    lines = out.decode().strip().splitlines()
    try:
        summary = json.loads(lines[-1]) if lines else None
    except json.JSONDecodeError:
        summary = None
    return proc.returncode or 0, summary


def _db(data: Path) -> sqlite3.Connection:
    return sqlite3.connect(f"file:{data / 'eif.sqlite'}?mode=ro", uri=True)


def newest_job(data: Path) -> str | None:
    if not (data / "eif.sqlite").exists():
        return None
    with _db(data) as c:
        row = c.execute("SELECT id FROM jobs ORDER BY created_ns DESC LIMIT 1").fetchone()
    return str(row[0]) if row else None


def job_state(data: Path, job_id: str) -> tuple[str, str | None]:
    with _db(data) as c:
        state, reason = c.execute(
            "SELECT state, reason FROM jobs WHERE id = ?", (job_id,)
        ).fetchone()
    return str(state), reason


def repeated_steps(data: Path, job_id: str) -> dict[str, int]:
    """Step ids the store has finished ok more than once, with how many times."""
    with _db(data) as c:
        rows = c.execute(
            "SELECT step_id, COUNT(*) FROM steps WHERE job_id = ? AND ok = 1"
            " GROUP BY step_id HAVING COUNT(*) > 1",
            (job_id,),
        ).fetchall()
    return {str(s): int(n) for s, n in rows}


def step_at(data: Path, job_id: str, t: float) -> str | None:
    """The step the job had started last at Unix time ``t``."""
    with _db(data) as c:
        row = c.execute(
            "SELECT json FROM events WHERE job_id = ? AND kind = 'step_started' AND t_ns <= ?"
            " ORDER BY seq DESC LIMIT 1",
            (job_id, int(t * 1e9)),
        ).fetchone()
    return str(json.loads(row[0])["step_id"]) if row else None


def fault_before(fired: list[Fired], t: float) -> str:
    before = [f for f in fired if f.t <= t]
    if not before:
        return "no fault before it"
    f = before[-1]
    return f"{f.fault.kind} on {f.fault.peer} {t - f.t:.1f} s before ({f.detail})"


async def one_job(
    k: int, args: argparse.Namespace, proxy: FaultProxy, tmp: Path, data: Path, known: set[str]
) -> JobOutcome:
    """Job ``k`` on a fresh cell, resumed while resumable; ``known``: earlier jobs' ids."""
    folder = tmp / f"job-{k:02d}"
    folder.mkdir()
    outcome = JobOutcome(k)
    sim = await Sim.start(Path(args.plan), args.seed + k, args.time_scale, folder)
    try:
        proxy.retarget(sim.upstreams())
        cell = folder / "proxied-cell.yaml"
        proxied_config(folder / "sim-cell.yaml", proxy.ports, cell)
        outcome.force_limit_n = (
            args.force_limit
            if args.force_limit is not None
            else press_limit_n(folder / "sim-cell.yaml", args.force_margin)
        )
        if args.direct:  # the control without the proxy's hop
            cell = folder / "sim-cell.yaml"
        common = ["--cell", str(cell), "--data", str(data)]
        for _ in range(args.max_resumes + 1):
            # no job stored yet (the cell could not be opened: a fault while connecting):
            # start again, as an operator would; else resume the stored job
            if outcome.job_id is None:
                argv = [str(args.plan), *common]
            else:
                argv = ["--resume", outcome.job_id, *common]
            proxy.enabled = True
            code, summary = await run_cli(argv, folder / "run.log")
            proxy.enabled = False
            if outcome.job_id is None:
                stored = newest_job(data)  # a run that died after storing its job
                outcome.job_id = (
                    summary["job_id"] if summary else (stored if stored not in known else None)
                )
            if summary is None:
                tail = (folder / "run.log").read_text(errors="replace").strip().splitlines()
                why = f"no summary: {tail[-1] if tail else '?'}"
            else:
                why = summary["error"]
            outcome.runs.append((code, why))
            if outcome.job_id is None:
                continue
            state, _ = job_state(data, outcome.job_id)
            if code == 1 and state in RESUMABLE:
                outcome.notes.append(f"exit 1 (failed) but the job is left {state}: {why}")
            if state not in RESUMABLE:
                break
    finally:
        proxy.enabled = False
        outcome.presses = await sim.stop()
    if outcome.job_id is not None:
        outcome.state, _ = job_state(data, outcome.job_id)
        outcome.repeats = repeated_steps(data, outcome.job_id)
    return outcome


async def main_async(args: argparse.Namespace) -> int:
    faults = (
        []
        if args.no_faults
        else schedule(args.seed, PEERS, until_s=args.until_s, mean_gap_s=args.mean_gap)
    )
    proxy = FaultProxy(dict.fromkeys(PEERS, ("127.0.0.1", 9)), faults)
    await proxy.start()
    player = asyncio.create_task(proxy.run())
    outcomes: list[JobOutcome] = []
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        if args.workdir:
            tmp = Path(args.workdir)
            tmp.mkdir(parents=True)
        else:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="eif-faults-")))
        data = tmp / "data"
        try:
            for k in range(1, args.jobs + 1):
                before = len(proxy.fired)
                known = {x.job_id for x in outcomes if x.job_id}
                o = await one_job(k, args, proxy, tmp, data, known)
                outcomes.append(o)
                kinds = Counter(f.fault.kind for f in proxy.fired[before:])
                peak = max((p["peak_n"] for p in o.presses), default=0.0)
                print(f"job {k:2d} {o.job_id} {o.state:<11} runs {len(o.runs)} "
                      f"exits {[c for c, _ in o.runs]} faults {dict(kinds)} "
                      f"presses {len(o.presses)} peak {peak:.1f} N", flush=True)  # fmt: skip
                for code, reason in o.runs:
                    if code != 0 and reason:
                        print(f"        exit {code}: {reason}", flush=True)
                for note in o.notes:
                    print("        NOTE " + note, flush=True)
                findings = report_job(o, data, proxy.fired, o.force_limit_n)
                for line in findings:
                    print("        FINDING " + line, flush=True)
        finally:
            player.cancel()
            await asyncio.gather(player, return_exceptions=True)
            await proxy.close()
        wall = time.monotonic() - t0
        return summarise(outcomes, proxy, args, wall)


def report_job(o: JobOutcome, data: Path, fired: list[Fired], limit: float) -> list[str]:
    lines = []
    if o.state not in ENDED_OK:
        reason = job_state(data, o.job_id)[1] if o.job_id else "no job stored"
        lines.append(f"job {o.job_id} ended {o.state}, not resumable: {reason}")
    for step, n in o.repeats.items():
        lines.append(f"job {o.job_id}: step {step} finished ok {n} times")
    for p in o.presses:
        if p["peak_n"] > limit:
            at = step_at(data, o.job_id, p["t"]) if o.job_id else None
            lines.append(
                f"job {o.job_id}: press {p['press']} peaked at {p['peak_n']:.1f} N > {limit:g} N"
                f"{' (still pressing when the cell stopped)' if p['ongoing'] else ''}"
                f" in step {at}, z {p['z_mm']:.2f} mm; {fault_before(fired, p['t'])}"
            )
    return lines


FAULT_KINDS = ("drop", "stall", "corrupt")


def summarise(
    outcomes: list[JobOutcome], proxy: FaultProxy, args: argparse.Namespace, wall: float
) -> int:
    states = Counter(o.state for o in outcomes)
    resumes = sum(len(o.runs) - 1 for o in outcomes)
    presses = [p for o in outcomes for p in o.presses]
    peaks = sorted(p["peak_n"] for p in presses)
    over = [p for o in outcomes for p in o.presses if p["peak_n"] > o.force_limit_n]
    limits = sorted({o.force_limit_n for o in outcomes})
    limit = "/".join(f"{x:g}" for x in limits) or "-"
    how = (
        "--force-limit"
        if args.force_limit is not None
        else f"the configured press force + {args.force_margin:g} of it"
    )
    repeats = sum(len(o.repeats) for o in outcomes)
    bad = [o for o in outcomes if o.state not in ENDED_OK]
    faults = "no proxy (control)" if args.direct else "no faults (control)" if args.no_faults else (
        f"seed {args.seed}, mean gap {args.mean_gap:g} s")  # fmt: skip
    print(f"plan {Path(args.plan).name}, {len(outcomes)} jobs, {faults}, time scale "
          f"{args.time_scale:g}x, {wall:.0f} s")  # fmt: skip
    print("faults applied: " + ", ".join(f"{k} {proxy.applied[k]}" for k in ("drop", "stall",
          "corrupt")) + "; effective: " + ", ".join(f"{k} {proxy.effective[k]}"
          for k in ("drop", "stall", "corrupt")))  # fmt: skip
    by_peer = Counter(f"{f.fault.peer}/{f.fault.kind}" for f in proxy.fired if f.effective)
    print("effective by peer: " + ", ".join(f"{k} {v}" for k, v in sorted(by_peer.items())))
    print("final states: " + ", ".join(f"{k} {v}" for k, v in sorted(states.items()))
          + f"; resumes {resumes}; not completed or resumable: {len(bad)}")  # fmt: skip
    print(f"finished steps repeated: {repeats}")
    if peaks:
        med = peaks[len(peaks) // 2]
        print(f"presses {len(peaks)}: median peak {med:.1f} N, max {peaks[-1]:.1f} N; "
              f"over {limit} N ({how}): {len(over)}")  # fmt: skip
    name = "faults-direct" if args.direct else "faults-no-faults" if args.no_faults else "faults"
    write_result(
        name,
        {
            "jobs": len(outcomes),
            "faults": faults,
            "faults applied": ", ".join(f"{k} {proxy.applied[k]}" for k in FAULT_KINDS),
            "faults effective": ", ".join(f"{k} {proxy.effective[k]}" for k in FAULT_KINDS),
            "final states": ", ".join(f"{k} {v}" for k, v in sorted(states.items())),
            "resumes": resumes,
            "jobs not completed or resumable": len(bad),
            "finished steps repeated": repeats,
            "presses": len(peaks),
            "median press peak N": round(peaks[len(peaks) // 2], 1) if peaks else None,
            "max press peak N": round(peaks[-1], 1) if peaks else None,
            "force limit N": limits[0] if len(limits) == 1 else limit,
            "force limit": how,
            "presses over the limit": len(over),
        },
        targets={
            "jobs not completed or resumable": "0 (issue 13)",
            "finished steps repeated": "0 (issue 13)",
            "presses over the limit": "0 (issue 13)",
        },
    )
    return 1 if bad or repeats or over else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=20)
    p.add_argument("--plan", default=str(REPO / "plans" / "tower.yaml"))
    p.add_argument("--seed", type=int, default=1, help="the fault schedule's seed")
    p.add_argument("--time-scale", type=float, default=10.0)
    p.add_argument("--mean-gap", type=float, default=8.0, help="mean seconds between faults")
    p.add_argument("--until-s", type=float, default=3600.0, help="schedule length (enabled s)")
    p.add_argument("--max-resumes", type=int, default=10)
    p.add_argument(
        "--force-limit", type=float, default=None,
        help="newtons (default: the cell config's press force plus --force-margin of it)",
    )  # fmt: skip
    p.add_argument(
        "--force-margin", type=float, default=PRESS_MARGIN,
        help="a press may peak this fraction past the configured press force",
    )  # fmt: skip
    p.add_argument(
        "--no-faults", action="store_true", help="the control: the proxy in place, no faults"
    )
    p.add_argument(
        "--direct", action="store_true", help="the control: the executor on the cell, no proxy"
    )
    p.add_argument("--workdir", help="keep the logs, cell configs and store here (a new folder)")
    args = p.parse_args()
    return asyncio.run(main_async(args))


if __name__ == "__main__":
    raise SystemExit(main())

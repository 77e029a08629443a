"""A soak of the service: many jobs through ``eif-exec serve --sim``, and how the server
process grows per job (RSS, open files, threads).

Starts ``python -m eif_exec serve --sim`` as a subprocess on 127.0.0.1 (a free port), its
data in a temporary folder, recording on, the simulated cell at ``--time-scale``; submits
``--plan`` over HTTP (``application/yaml``) one job at a time and waits for each to end (a
job left interrupted or paused, e.g. by a camera timeout on a loaded machine, is resumed
through the API up to ``--max-resumes`` times). After each job it samples the RSS
(``/proc/PID/status`` VmRSS), open files (``/proc/PID/fd``) and threads (``/proc/PID/task``)
of the server's process tree (the API process and the worker process it starts for the
executor and the simulated cell), then prints the growth per job (least-squares slopes over
the samples after jobs 1..N and after jobs ``--warmup``..N; the sample before job 1 is left
out, as the first job loads the model), the totals, the jobs by final state, and the CPU
the client and the server used (the client only polls every 0.2 s: it should be a small
fraction of the server's). Stops the server with SIGINT. Linux only (``/proc``).

    .venv/bin/python benchmarks/bench_soak.py [--jobs 100] [--plan plans/tower.yaml]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx
from results import write_result

REPO = Path(__file__).resolve().parents[1]
ENDED = ("completed", "failed", "cancelled")
RESUMABLE = ("interrupted", "paused")
START_TIMEOUT_S = 90.0
JOB_TIMEOUT_S = 600.0


@dataclass
class Sample:
    job: int
    rss_kb: int
    fds: int
    threads: int


def tree(pid: int) -> list[int]:
    """``pid`` and its live descendants (``serve --sim`` runs the executor and the simulated
    cell in a worker process of its own: the service is both)."""
    out, i = [pid], 0
    while i < len(out):
        for task in os.listdir(f"/proc/{out[i]}/task"):
            try:
                children = Path(f"/proc/{out[i]}/task/{task}/children").read_text()
            except OSError:  # gone meanwhile
                continue
            out += [int(c) for c in children.split()]
        i += 1
    return out


def sample(pid: int, job: int) -> Sample:
    """The resident set (kB), open file descriptors and threads of the server's process
    tree now."""
    rss = fds = threads = 0
    for p in tree(pid):
        try:
            status = Path(f"/proc/{p}/status").read_text()
            fds += len(os.listdir(f"/proc/{p}/fd"))
            threads += len(os.listdir(f"/proc/{p}/task"))
        except OSError:  # a process that ended meanwhile
            continue
        rss += int(re.search(r"^VmRSS:\s+(\d+) kB", status, re.M).group(1))  # type: ignore[union-attr]
    return Sample(job, rss, fds, threads)


def cpu_s(pid: int) -> float:
    """User + system CPU seconds the server's live process tree has used (``/proc/PID/stat``)."""
    total = 0.0
    for p in tree(pid):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def slope(xs: list[int], ys: list[int]) -> float:
    """Least-squares growth of ``ys`` per unit of ``xs`` (0 with fewer than two points)."""
    if len(xs) < 2 or len(set(xs)) < 2:
        return 0.0
    return statistics.linear_regression(xs, ys).slope


def free_port() -> int:
    """A port nothing listens on now (bound and released: another process could take it
    before the server binds, so the server's start is checked with ``/healthz``)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def start_server(data: Path, time_scale: float, log: IO[str]) -> tuple[subprocess.Popen[str], str]:
    """``eif-exec serve --sim`` on 127.0.0.1 at a free port, its stderr to ``log``; the
    process and its URL once ``/healthz`` answers. (The service's log does not say where it
    listens once its logging is configured, so port 0 would leave us guessing.)"""
    env = {**os.environ, "EIF_SIM_TIME_SCALE": str(time_scale), "EIF_RECORD": "true",
           "PYTHONUNBUFFERED": "1"}  # fmt: skip
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "eif_exec", "serve", "--sim", "--host", "127.0.0.1",
         "--port", str(port), "--data", str(data)],
        cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=log, text=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        time.sleep(0.5)
    proc.kill()
    proc.wait()
    raise RuntimeError("eif-exec serve did not start (see its log)")


def run_job(c: httpx.Client, plan: bytes, max_resumes: int) -> tuple[dict[str, Any], int]:
    """Submit the plan, wait for the job to end (resuming it when it stops resumable, at
    most ``max_resumes`` times); its last record and how many resumes it took."""
    r = c.post("/api/v1/jobs", content=plan, headers={"content-type": "application/yaml"})
    r.raise_for_status()
    job_id = r.json()["id"]
    resumes = 0
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while True:
        job: dict[str, Any] = c.get(f"/api/v1/jobs/{job_id}").json()
        if job["state"] in ENDED:
            return job, resumes
        if job["state"] in RESUMABLE:
            if resumes >= max_resumes:
                return job, resumes
            resumes += 1
            c.post(f"/api/v1/jobs/{job_id}/resume").raise_for_status()
        if time.monotonic() > deadline:
            return job, resumes
        time.sleep(0.2)


def report(samples: list[Sample], warmup: int) -> list[str]:
    lines = []
    first, last = samples[0], samples[-1]
    # the sample before the first job is left out of the fits: the first job loads the
    # segmentation model and warms every cache, a one-off step, not growth
    fits = (("jobs 1..N", samples[1:]), (f"jobs {warmup}..N", samples[warmup:]))
    for label, part in fits:
        if len(part) < 2:
            continue
        xs = [s.job for s in part]
        lines.append(
            f"growth per job ({label}, {len(part)} samples): "
            f"RSS {slope(xs, [s.rss_kb for s in part]):.1f} KB/job, "
            f"files {slope(xs, [s.fds for s in part]):.3f}/job, "
            f"threads {slope(xs, [s.threads for s in part]):.3f}/job"
        )
    lines.append(
        f"totals (before job 1 -> after job {last.job}): "
        f"RSS {first.rss_kb / 1024:.1f} -> {last.rss_kb / 1024:.1f} MB "
        f"(peak {max(s.rss_kb for s in samples) / 1024:.1f}), "
        f"files {first.fds} -> {last.fds} (max {max(s.fds for s in samples)}), "
        f"threads {first.threads} -> {last.threads} (max {max(s.threads for s in samples)})"
    )
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=100)
    p.add_argument("--plan", default=str(REPO / "plans" / "tower.yaml"))
    p.add_argument("--time-scale", type=float, default=150.0)
    p.add_argument("--warmup", type=int, default=10, help="jobs left out of the second fit")
    p.add_argument("--max-resumes", type=int, default=3)
    p.add_argument("--log", help="the server's log (default: in the temporary folder)")
    args = p.parse_args()
    plan = Path(args.plan).read_bytes()
    states: Counter[str] = Counter()
    resumed = 0
    with tempfile.TemporaryDirectory(prefix="eif-soak-") as tmp:
        log_path = Path(args.log) if args.log else Path(tmp) / "serve.log"
        with open(log_path, "w", encoding="utf-8") as log:
            proc, url = start_server(Path(tmp) / "data", args.time_scale, log)
            samples: list[Sample] = []
            t0, c0 = time.monotonic(), resource.getrusage(resource.RUSAGE_SELF)
            server_c0 = cpu_s(proc.pid)
            try:
                with httpx.Client(base_url=url, timeout=30) as c:
                    samples.append(sample(proc.pid, 0))
                    for k in range(1, args.jobs + 1):
                        job, n = run_job(c, plan, args.max_resumes)
                        states[job["state"]] += 1
                        resumed += n
                        s = sample(proc.pid, k)
                        samples.append(s)
                        print(f"job {k:3d} {job['id']} {job['state']:<11} resumes {n} "
                              f"RSS {s.rss_kb / 1024:7.1f} MB files {s.fds:3d} "
                              f"threads {s.threads:3d}", flush=True)  # fmt: skip
                        if job["state"] != "completed" and job.get("reason"):
                            print(f"        reason: {job['reason']}", flush=True)
                wall = time.monotonic() - t0
                c1 = resource.getrusage(resource.RUSAGE_SELF)
                server_cpu = cpu_s(proc.pid) - server_c0
            finally:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    client_cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    print(f"plan {Path(args.plan).name}, {args.jobs} jobs, time scale {args.time_scale:g}x, "
          f"recording on, {wall:.0f} s ({wall / args.jobs:.1f} s per job)")  # fmt: skip
    for line in report(samples, args.warmup):
        print(line)
    print("final states: " + ", ".join(f"{k} {v}" for k, v in sorted(states.items()))
          + f"; resumes {resumed}")  # fmt: skip
    print(f"CPU: client {client_cpu:.1f} s ({100 * client_cpu / wall:.1f} % of one core), "
          f"server {server_cpu:.1f} s ({100 * server_cpu / wall:.0f} %)")  # fmt: skip
    figures: dict[str, object] = {
        "jobs": args.jobs,
        "s per job": round(wall / args.jobs, 1),
        "completed": f"{states['completed']}/{args.jobs}",
        "final states": ", ".join(f"{k} {v}" for k, v in sorted(states.items())),
        "resumes": resumed,
    }
    growth: list[dict[str, object]] = []
    fits = (("jobs 1..N", samples[1:]), (f"jobs {args.warmup}..N", samples[args.warmup :]))
    for label, part in fits:
        if len(part) >= 2:
            xs = [s.job for s in part]
            growth.append({
                "fit": label, "samples": len(part),
                "RSS KB/job": round(slope(xs, [s.rss_kb for s in part]), 1),
                "files/job": round(slope(xs, [s.fds for s in part]), 3),
                "threads/job": round(slope(xs, [s.threads for s in part]), 3),
            })  # fmt: skip
    first, last = samples[0], samples[-1]
    figures |= {
        "growth": growth,
        "RSS MB before job 1": round(first.rss_kb / 1024, 1),
        "RSS MB after the last job": round(last.rss_kb / 1024, 1),
        "open files before / after": f"{first.fds} / {last.fds}",
        "threads before / after": f"{first.threads} / {last.threads}",
        "client CPU s": round(client_cpu, 1),
        "server CPU s (its process tree)": round(server_cpu, 1),
    }
    write_result(
        "soak", figures, targets={"completed": "every job (resumed if it stopped resumable)"}
    )
    return 0 if states["completed"] == args.jobs else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""The running job's pace under hostile clients (issue 32's targets), in one run: the service
(``eif-exec serve --sim``, a process of its own, its worker process running tower jobs
back to back) is measured through interleaved phases, ``--rounds`` (3) of

    quiet, slowloris, quiet, MJPEG viewers

and a last quiet one:

- **slowloris** (``--slowloris-s``, 60 s over the rounds): 127.0.0.1 opens ``--attackers``
  (21,000 over the rounds, 350 a second) connections, each sending a request's headers a
  line at a time every ``--trickle`` seconds and never ending them; a refused or closed
  one is closed on this side too (the descriptors stay below the limit), the others held;
- **MJPEG viewers** (``--viewers-s``, 60 s over the rounds): ``--viewers`` (200)
  ``camera.mjpg`` streams asked from 127.0.0.3-6 (the per-address cap is 100), read and
  thrown away by one thread; past ``max_camera_streams`` (``--camera-streams``, default
  the service's own) they are refused.

Throughout, 127.0.0.2 asks ``GET /healthz`` twice a second. The pace is the steps the jobs
finished per second (their ``StepFinished`` events' times, from the store after the run);
each attack's pace over all its phases is divided by the pace over all the quiet phases
(the machine is shared: short interleaved phases, so that the other work's drift falls on
both alike). Beside each: the CPU the worker, the API process and this harness used (the
harness, the attacker included, shares the cores: a real attacker would not), the worker's
CPU a step, and the share of the time the worker waited for a core (``schedstat``): a job
slowed by the cores' contention, not by the service, keeps its CPU a step and waits more.
With the kernel's autogroup scheduling the cores are shared between sessions first and by
nice values only within one: the harness and the service are one session, so what the
attacker uses comes out of the worker's share (``--attacker-nice`` changes its part of
that share only); ``--attacker-session`` runs it in a session of its own, as an attacker
on another machine would be.
The worker is kept busy throughout: before each phase (outside its timing) the queue is
topped up to ``--queued`` jobs, and after the run the jobs' ``running`` intervals (their
state events in the store) must cover every phase but for the moves from one job to the
next (``MAX_IDLE_S``) and the queue must never have been empty at a phase's end: else the
run fails with the phases that were not covered (a pace without a running job means
nothing). Prints and writes ``docs/results/hostile.json``. Targets only 127.0.0.x.

    .venv/bin/python benchmarks/bench_hostile.py [--attackers 21000] [--viewers 200]
        [--camera-streams 200 --result hostile_200] [--attacker-nice 19 --result ...]
        [--attacker-session --result hostile_apart] [--api-nice 0 --result ...]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from answers import answered
from results import write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from eif_exec.events import TERMINAL_STATES, JobStateChanged, StepFinished  # noqa: E402
from eif_exec.store import open_store  # noqa: E402

TOWER = (REPO / "plans" / "tower.yaml").read_bytes()
REQUEST = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
VIEWER_ADDRESSES = ("127.0.0.3", "127.0.0.4", "127.0.0.5", "127.0.0.6")
MAX_IDLE_S = 5.0
"""The longest a phase may go without a running job (one job's end to the next's start
takes about a second; a loaded machine, a few): longer, and the run fails."""


class NotBusyError(RuntimeError):
    """The worker was not running a job throughout every phase."""


def top_up(c: httpx.Client, queued: int) -> tuple[int, list[str]]:
    """Submit tower jobs until ``queued`` wait; how many waited before, and the new ids.
    A 503 (the store busy on a loaded machine: the service says so) is asked again for up
    to a minute: this is between the phases, outside their timing."""
    deadline = time.monotonic() + 60
    while True:
        r = c.get("/api/v1/jobs", params={"state": "queued", "limit": 1})
        if r.status_code != 503 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    r.raise_for_status()
    waiting = int(r.json()["total"])
    if waiting >= queued:
        return waiting, []
    while True:
        r = c.post("/api/v1/jobs", params={"copies": queued - waiting}, content=TOWER,
                   headers={"content-type": "application/yaml"})  # fmt: skip
        if r.status_code != 503 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    r.raise_for_status()
    return waiting, r.headers["X-EIF-Job-Ids"].split(",")


def running_intervals(events: list[Any]) -> list[tuple[float, float]]:
    """A job's stretches in ``running`` (time.time() seconds), from its state events; one
    still running at the end runs to infinity."""
    out: list[tuple[float, float]] = []
    since: float | None = None
    for e in events:
        if not isinstance(e, JobStateChanged):
            continue
        t = e.t_ns / 1e9
        if e.state == "running" and since is None:
            since = t
        elif e.state != "running" and since is not None:
            out.append((since, t))
            since = None
    if since is not None:
        out.append((since, float("inf")))
    return out


def idle_stretches(
    intervals: list[tuple[float, float]], t0: float, t1: float
) -> list[tuple[float, float]]:
    """The stretches of ``[t0, t1]`` that no interval covers."""
    out: list[tuple[float, float]] = []
    at = t0
    for a, b in sorted(intervals):
        if b <= at:
            continue
        if a >= t1:
            break
        if a > at:
            out.append((at, a))
        at = max(at, b)
        if at >= t1:
            break
    if at < t1:
        out.append((at, t1))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def start_service(
    data: Path, scale: float, extra: dict[str, str]
) -> tuple[subprocess.Popen[bytes], str]:
    port = _free_port()
    env = {**os.environ, "EIF_SIM_TIME_SCALE": str(scale), "EIF_RECORD": "false", **extra}
    with (data / "serve.log").open("wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "eif_exec", "serve", "--sim", "--port", str(port),
             "--data", str(data / "svc")],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err,
        )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while True:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"{base}/readyz", timeout=5).status_code == 200:
                return proc, base
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the service did not start: {(data / 'serve.log').read_text()}")
        time.sleep(0.5)


@dataclass
class Other:
    """127.0.0.2's ``GET /healthz`` twice a second: (time.time(), seconds, status)."""

    port: int
    answers: list[tuple[float, float, int]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        while not self.stop.is_set():
            t0 = time.monotonic()
            wall = time.time()
            try:
                with socket.create_connection(("127.0.0.1", self.port), 10, ("127.0.0.2", 0)) as s:
                    s.sendall(
                        b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
                    )
                    data = b""
                    while chunk := s.recv(65536):
                        data += chunk
                status = int(data.split(b" ", 2)[1])
            except (OSError, ValueError, IndexError):
                status = 0
            self.answers.append((wall, time.monotonic() - t0, status))
            self.stop.wait(0.5)


def slowloris(port: int, attackers: int, seconds: float, trickle: float) -> dict[str, int]:
    """The attack phase; what became of the connections. A selector tells which ones the
    service answered or closed (counted and closed here); the held ones get a header line
    every ``trickle`` seconds."""
    out = {"opened": 0, "refused_503": 0, "closed_408": 0, "closed": 0, "connect_failed": 0}
    sel = selectors.DefaultSelector()
    head = f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n".encode()
    t0 = time.monotonic()
    end = t0 + seconds
    sent = 0
    trickled = t0
    while (now := time.monotonic()) < end:
        due = min(attackers, int((now - t0) / seconds * attackers) + 1)
        while sent < due:
            sent += 1
            try:
                s = socket.create_connection(("127.0.0.1", port), 2, ("127.0.0.1", 0))
                s.sendall(head)
                s.setblocking(False)
            except OSError:
                out["connect_failed"] += 1
                continue
            out["opened"] += 1
            sel.register(s, selectors.EVENT_READ)
        for got in answered(sel, 0.01):
            if got.startswith(b"HTTP/1.1 503"):
                out["refused_503"] += 1
            elif got.startswith(b"HTTP/1.1 408"):
                out["closed_408"] += 1
            else:
                out["closed"] += 1
        if now - trickled >= trickle:
            trickled = now
            for key in list(sel.get_map().values()):
                conn = key.fileobj
                assert isinstance(conn, socket.socket)
                with contextlib.suppress(OSError):
                    conn.send(b"X-a: b\r\n")
    held = [key.fileobj for key in sel.get_map().values()]
    out["held_at_the_end"] = len(held)
    for conn in held:
        assert isinstance(conn, socket.socket)
        conn.close()
    return out


def viewers(port: int, count: int, seconds: float) -> dict[str, int]:
    """The MJPEG phase: ``count`` streams read and thrown away for ``seconds``."""
    sel = selectors.DefaultSelector()
    out = {"streams": 0, "refused": 0, "bytes": 0}
    socks: list[socket.socket] = []
    for i in range(count):
        addr = VIEWER_ADDRESSES[i % len(VIEWER_ADDRESSES)]
        try:
            s = socket.create_connection(("127.0.0.1", port), 10, (addr, 0))
            s.sendall(b"GET /api/v1/cell/camera.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        except OSError:
            out["refused"] += 1
            continue
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        socks.append(s)
    first: dict[socket.socket, bytes] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for key, _ in sel.select(0.5):
            sock = key.fileobj
            assert isinstance(sock, socket.socket)
            try:
                chunk = sock.recv(262144)
            except BlockingIOError:
                continue
            except OSError:
                chunk = b""
            if not chunk:
                sel.unregister(sock)
                continue
            out["bytes"] += len(chunk)
            if sock not in first:
                first[sock] = chunk
    out["streams"] = sum(1 for c in first.values() if c.startswith(b"HTTP/1.1 200"))
    out["refused"] += sum(1 for c in first.values() if not c.startswith(b"HTTP/1.1 200"))
    for s in socks:
        s.close()
    return out


TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """A process's CPU time so far (user and system, ``/proc/PID/stat``); 0 once gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICKS


def _children(pid: int) -> list[int]:
    """The child processes of ``pid`` (the worker is started by one of its threads)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):
            out += [int(x) for x in (task / "children").read_text().split()]
    return out


def _wait_s(pid: int) -> float:
    """Seconds the threads of ``pid`` have spent runnable but waiting for a core
    (``/proc/PID/task/*/schedstat``, second field)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            total += int((task / "schedstat").read_text().split()[1])
    return total / 1e9


def cpu_now(service: int) -> dict[str, float]:
    """CPU seconds so far of the API process, its worker process(es) and this harness
    (the attacker, the viewers and 127.0.0.2's client: they share the cores), and the
    seconds the worker waited for a core."""
    workers = _children(service)
    return {
        "api": _cpu_s(service),
        "worker": sum(_cpu_s(c) for c in workers),
        "harness": time.process_time(),
        "worker_wait": sum(_wait_s(c) for c in workers),
    }


KINDS = ("quiet", "slowloris", "viewers")


def niced(nice: int, run: Any) -> Any:
    """``run()`` in a thread of its own at ``nice`` (Linux: a thread's own nice value)."""
    out: list[Any] = []

    def target() -> None:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
        out.append(run())

    thread = threading.Thread(target=target, name="attacker")
    thread.start()
    thread.join()
    return out[0]


def in_session(attack: tuple[int, int, float, float]) -> tuple[dict[str, int], float]:
    """The slowloris in a process of its own, in a session of its own: with the kernel's
    autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``) the cores are
    shared between sessions first, so its CPU comes out of another share than the
    service's, as an attacker's on another machine would; its outcome and CPU seconds."""
    child = subprocess.Popen(
        [sys.executable, __file__, "--attack", *map(str, attack)],
        stdout=subprocess.PIPE, start_new_session=True, cwd=REPO,
    )  # fmt: skip
    assert child.stdout is not None
    out = json.loads(child.stdout.read())
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise RuntimeError(f"the attacker's process exited with {child.returncode}")
    return out, usage.ru_utime + usage.ru_stime


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--attackers", type=int, default=21000, help="in all, over the rounds")
    p.add_argument("--slowloris-s", type=float, default=60.0, help="in all, over the rounds")
    p.add_argument("--trickle", type=float, default=5.0)
    p.add_argument("--viewers", type=int, default=200)
    p.add_argument("--viewers-s", type=float, default=60.0, help="in all, over the rounds")
    p.add_argument("--quiet-s", type=float, default=15.0, help="each quiet phase")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--camera-streams", type=int, default=None,
                   help="the service's max_camera_streams (default: its own)")  # fmt: skip
    p.add_argument("--attacker-nice", type=int, default=None,
                   help="run the slowloris at this nice value, below the service's: a "
                   "stand-in for an attacker on another machine (the viewers read as "
                   "before: a starved reader would be a slower client)")  # fmt: skip
    p.add_argument("--attacker-session", action="store_true",
                   help="run the slowloris in a process of its own in a session of its own "
                   "(its own autogroup: a stand-in for an attacker on another machine; its "
                   "CPU counted in the harness's)")  # fmt: skip
    p.add_argument("--attack", nargs=4, default=None, metavar=("PORT", "N", "S", "TRICKLE"),
                   help=argparse.SUPPRESS)  # fmt: skip
    p.add_argument("--api-nice", type=int, default=None,
                   help="the service's api_nice (default: its own); the API's and the "
                   "worker's nice values are recorded")  # fmt: skip
    p.add_argument("--result", default="hostile",
                   help="the result file's name (docs/results/NAME.json)")  # fmt: skip
    p.add_argument("--time-scale", type=float, default=25.0)
    p.add_argument("--queued", type=int, default=12,
                   help="jobs kept queued: topped up to this before each phase")  # fmt: skip
    args = p.parse_args()
    if args.attack is not None:  # the attacker's process of --attacker-session
        port, count, seconds, trickle = args.attack
        print(json.dumps(slowloris(int(port), int(count), float(seconds), float(trickle))))
        return 0
    print(f"load average at the start: {os.getloadavg()}", flush=True)
    streams = args.camera_streams
    env = {} if streams is None else {"EIF_MAX_CAMERA_STREAMS": str(streams)}
    if args.api_nice is not None:
        env["EIF_API_NICE"] = str(args.api_nice)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        proc, base = start_service(data, args.time_scale, env)
        port = int(base.rsplit(":", 1)[1])
        phases: list[tuple[str, float, float]] = []
        outcome: dict[str, list[dict[str, int]]] = {"slowloris": [], "viewers": []}
        cpu: list[dict[str, float]] = []
        loads: list[float] = []
        waiting: list[int] = []
        """How many jobs were queued after each phase (before its top-up)."""
        other = Other(port)
        ids: list[str] = []
        client = httpx.Client(base_url=base, timeout=60)
        try:
            ids += top_up(client, args.queued)[1]
            deadline = time.monotonic() + 300
            while client.get(f"/api/v1/jobs/{ids[0]}").json()["progress"]["steps_done"] < 3:
                if time.monotonic() > deadline:
                    raise RuntimeError("the first job never started")
                time.sleep(0.5)
            nices = [os.getpriority(os.PRIO_PROCESS, x) for x in [proc.pid, *_children(proc.pid)]]
            print(f"nice: the API's {nices[0]}, its worker's {nices[1:]}", flush=True)
            thread = threading.Thread(target=other.run, daemon=True)
            thread.start()

            def phase(kind: str, run: Any) -> None:
                if phases:
                    before, new = top_up(client, args.queued)
                    waiting.append(before)
                    ids.extend(new)
                t0, cpu0 = time.time(), cpu_now(proc.pid)
                elsewhere = 0.0  # the attacker's CPU in its own process
                if kind == "slowloris" and args.attacker_session:
                    result, elsewhere = in_session(attack)
                elif kind == "slowloris" and args.attacker_nice is not None:
                    result = niced(args.attacker_nice, run)
                else:
                    result = run()
                t1 = time.time()
                phases.append((kind, t0, t1))
                cpu1 = cpu_now(proc.pid)
                cpu.append({k: cpu1[k] - cpu0[k] for k in cpu0})
                cpu[-1]["harness"] += elsewhere
                loads.append(os.getloadavg()[0])
                if result is not None:
                    outcome[kind].append(result)
                used = {k: round(v / (t1 - t0), 3) for k, v in cpu[-1].items()}
                print(f"{kind}: {t1 - t0:.0f} s {result or ''} cores {used} "
                      f"load {loads[-1]:.2f}", flush=True)  # fmt: skip

            n = args.rounds
            attack = (port, args.attackers // n, args.slowloris_s / n, args.trickle)
            for _ in range(n):
                phase("quiet", lambda: time.sleep(args.quiet_s))
                phase("slowloris", lambda: slowloris(*attack))
                phase("quiet", lambda: time.sleep(args.quiet_s))
                phase("viewers", lambda: viewers(port, args.viewers, args.viewers_s / n))
            phase("quiet", lambda: time.sleep(args.quiet_s))
            waiting.append(top_up(client, 0)[0])
            other.stop.set()
            thread.join(30)
        finally:
            client.close()
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        with open_store(data / "svc" / "eif.sqlite") as store:
            events = {job_id: list(store.events(job_id)) for job_id in ids}
        step_times = [
            e.t_ns / 1e9
            for evs in events.values()
            for e in evs
            if isinstance(e, StepFinished) and e.ok
        ]
        running = [iv for evs in events.values() for iv in running_intervals(evs)]
        ended = [e.state for evs in events.values() for e in evs
                 if isinstance(e, JobStateChanged) and e.state in TERMINAL_STATES]  # fmt: skip
    idle = [idle_stretches(running, t0, t1) for _, t0, t1 in phases]
    print(f"jobs: {len(ids)} submitted, {ended.count('completed')} completed, "
          f"{len(ended) - ended.count('completed')} ended otherwise; queued at each phase's "
          f"end: {waiting}", flush=True)  # fmt: skip
    bad = [
        f"{kind} phase {i} ({t1 - t0:.0f} s): queued at its end {waiting[i]}, without a job "
        f"{sum(b - a for a, b in idle[i]):.1f} s, longest {max(b - a for a, b in idle[i]):.1f} s"
        for i, (kind, t0, t1) in enumerate(phases)
        if waiting[i] == 0 or any(b - a > MAX_IDLE_S for a, b in idle[i])
    ]
    if bad or len(ended) != ended.count("completed"):
        raise NotBusyError(
            "the worker was not kept busy (or a job did not complete): the pace ratios mean "
            f"nothing; ended: {ended}; phases: " + "; ".join(bad)
        )

    def of(kind: str) -> list[int]:
        return [i for i, ph in enumerate(phases) if ph[0] == kind]

    summary: dict[str, dict[str, Any]] = {}
    for kind in KINDS:
        idx = of(kind)
        seconds = sum(phases[i][2] - phases[i][1] for i in idx)
        steps = sum(sum(phases[i][1] <= t < phases[i][2] for t in step_times) for i in idx)
        used = {k: sum(cpu[i][k] for i in idx) for k in cpu[0]}
        answers = [a for a in other.answers for i in idx if phases[i][1] <= a[0] < phases[i][2]]
        summary[kind] = {
            "phase": kind,
            "phases": len(idx),
            "seconds": round(seconds, 1),
            "steps": steps,
            "steps/s": round(steps / seconds, 3),
            "worker CPU (cores)": round(used["worker"] / seconds, 3),
            "worker CPU s a step": round(used["worker"] / max(steps, 1), 3),
            "worker waiting for a core (share)": round(used["worker_wait"] / seconds, 3),
            "no job running (s)": round(sum(b - a for i in idx for a, b in idle[i]), 1),
            "API CPU (cores)": round(used["api"] / seconds, 3),
            "harness CPU (cores)": round(used["harness"] / seconds, 3),
            "127.0.0.2 slowest /healthz (s)": round(max((a[1] for a in answers), default=0), 3),
            "127.0.0.2 unanswered": sum(1 for a in answers if a[2] != 200),
            "load average": f"{min(loads[i] for i in idx):.1f}-{max(loads[i] for i in idx):.1f}",
        }
    quiet = summary["quiet"]["steps/s"]
    for kind in KINDS:
        print(summary[kind], flush=True)
    sl = {k: sum(o[k] for o in outcome["slowloris"]) for k in outcome["slowloris"][0]}
    vw = {k: sum(o[k] for o in outcome["viewers"]) for k in outcome["viewers"][0]}
    figures: dict[str, Any] = {
        "phases": [summary[k] for k in KINDS],
        "rounds": n,
        "slowloris: connections opened": sl["opened"],
        "slowloris: refused with a 503": sl["refused_503"],
        "slowloris: closed with a 408": sl["closed_408"],
        "slowloris: connect failed": sl["connect_failed"],
        "slowloris: pace / quiet pace": round(summary["slowloris"]["steps/s"] / quiet, 3),
        "slowloris: 127.0.0.2's slowest answer (s)":
            summary["slowloris"]["127.0.0.2 slowest /healthz (s)"],
        "viewers: streams asked (each round)": args.viewers,
        "viewers: streams served (each round)": vw["streams"] // n,
        "viewers: refused (each round)": vw["refused"] // n,
        "viewers: MiB sent": round(vw["bytes"] / 2**20, 1),
        "viewers: pace / quiet pace": round(summary["viewers"]["steps/s"] / quiet, 3),
        "quiet: 127.0.0.2's slowest answer (s)": summary["quiet"]["127.0.0.2 slowest /healthz (s)"],
        "127.0.0.2: every answer a 200": all(a[2] == 200 for a in other.answers),
        "time scale": args.time_scale,
        "jobs run": ended.count("completed"),
        "max_camera_streams": args.camera_streams or "default",
        "nice: the API's, its worker's": f"{nices[0]}, {', '.join(map(str, nices[1:]))}",
        "attacker's nice": args.attacker_nice if args.attacker_nice is not None else "harness's",
        "attacker's session": "its own" if args.attacker_session else "the harness's",
    }  # fmt: skip
    write_result(
        args.result,
        figures,
        targets={
            "slowloris: pace / quiet pace": "0.9 or more",
            "slowloris: 127.0.0.2's slowest answer (s)": "under 1",
            "viewers: pace / quiet pace": "0.9 or more",
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

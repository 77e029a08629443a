"""A seeded TCP fault proxy for the fault-injection benchmark (``bench_faults.py``).

``FaultProxy`` listens on 127.0.0.1 (an ephemeral port per peer) and forwards each
connection to the peer's upstream address (``retarget`` points a peer elsewhere: a
restarted cell keeps the proxy's ports). ``schedule(seed, ...)`` draws the faults; the same
seed gives the same schedule (the same kinds, peers, gaps, stall lengths and bytes), so a
run can be repeated. What a fault hits depends on what flows through the peer when it fires,
which wall-clock timing decides.

The faults, counted per kind as *applied* (the schedule reached them) and *effective* (they
touched traffic):

* ``drop``: every open connection of the peer is aborted (both sides), as a cable pulled or
  a peer process gone. None open: the next connection of the peer is dropped on its first
  bytes.
* ``stall``: for ``stall_s`` seconds (0.5-3 by default) the peer's bytes are held in both
  directions, then delivered in order: a peer that stops answering for a while.
* ``corrupt``: one byte of the next chunk the peer sends to the client (the executor) is
  flipped (xor with a non-zero mask): a device answering garbage. Only answers are corrupted,
  never what the executor sends: TCP's checksums make a flipped command byte something a
  buggy client does, not the network, and the simulator is not what is under test.

The schedule's clock runs only while the proxy is ``enabled`` (the benchmark enables it while
an executor runs), so cell restarts between jobs do not use up faults.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

FaultKind = Literal["drop", "stall", "corrupt"]
KINDS: tuple[FaultKind, ...] = ("drop", "stall", "corrupt")
CHUNK = 65536
TICK_S = 0.02  # how often the schedule's clock advances


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``at_s`` enabled seconds after the schedule starts, on ``peer``.
    ``stall_s`` is used by a stall, ``byte`` (modulo the chunk's length) and ``mask`` by a
    corrupt; every fault draws all three, so the stream does not depend on the kinds."""

    at_s: float
    kind: FaultKind
    peer: str
    stall_s: float
    byte: int
    mask: int


def schedule(
    seed: int,
    peers: list[str],
    *,
    until_s: float,
    mean_gap_s: float = 8.0,
    kinds: tuple[FaultKind, ...] = KINDS,
    stall_s: tuple[float, float] = (0.5, 3.0),
) -> list[Fault]:
    """Faults at exponential gaps (mean ``mean_gap_s``) up to ``until_s`` enabled seconds,
    each of a kind and on a peer drawn uniformly: a pure function of its arguments."""
    rng = random.Random(seed)
    faults: list[Fault] = []
    t = 0.0
    while True:
        t += rng.expovariate(1.0 / mean_gap_s)
        kind, peer = rng.choice(kinds), rng.choice(peers)
        stall, byte, mask = rng.uniform(*stall_s), rng.randrange(1 << 20), rng.randrange(1, 256)
        if t > until_s:
            return faults
        faults.append(Fault(round(t, 3), kind, peer, round(stall, 3), byte, mask))


@dataclass
class Fired:
    """A fault as it went: when (Unix seconds), and what it touched (``detail``)."""

    t: float
    fault: Fault
    effective: bool
    detail: str


@dataclass(eq=False)  # by identity: links live in sets
class _Link:
    client: asyncio.StreamWriter
    server: asyncio.StreamWriter

    def abort(self) -> None:
        """Drop both sides at once (unsent bytes lost): the fault."""
        for w in (self.client, self.server):
            w.transport.abort()

    def close(self) -> None:
        """Close both sides after their buffered bytes (one side ended its stream)."""
        for w in (self.client, self.server):
            if not w.transport.is_closing():
                w.close()


@dataclass
class _Peer:
    name: str
    upstream: tuple[str, int]
    server: asyncio.Server | None = None
    port: int = 0
    links: set[_Link] = field(default_factory=set)
    stalled_until: float = 0.0  # loop time
    stall: Fired | None = None
    drop_next: Fired | None = None
    corrupts: list[Fired] = field(default_factory=list)


class FaultProxy:
    """The proxy (see the module docstring). ``start`` in a running loop; ``ports`` then
    holds where each peer listens; ``run`` plays the schedule until it ends or ``close``."""

    def __init__(self, upstreams: dict[str, tuple[str, int]], faults: list[Fault]) -> None:
        self._peers = {name: _Peer(name, addr) for name, addr in upstreams.items()}
        self.faults = faults
        self.enabled = False
        self.clock_s = 0.0
        """Enabled seconds so far: the schedule's clock."""
        self.fired: list[Fired] = []
        self.applied: Counter[str] = Counter()
        self.effective: Counter[str] = Counter()
        self._tasks: set[asyncio.Task[None]] = set()

    @property
    def ports(self) -> dict[str, int]:
        return {name: p.port for name, p in self._peers.items()}

    async def start(self) -> None:
        for peer in self._peers.values():

            async def handle(
                r: asyncio.StreamReader, w: asyncio.StreamWriter, peer: _Peer = peer
            ) -> None:
                await self._handle(peer, r, w)

            peer.server = await asyncio.start_server(handle, "127.0.0.1", 0)
            peer.port = peer.server.sockets[0].getsockname()[1]

    def retarget(self, upstreams: dict[str, tuple[str, int]]) -> None:
        """Point peers at new upstream addresses (new connections go there)."""
        for name, addr in upstreams.items():
            self._peers[name].upstream = addr

    async def close(self) -> None:
        for peer in self._peers.values():
            for link in list(peer.links):
                link.abort()
            if peer.server is not None:
                peer.server.close()
                await peer.server.wait_closed()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    # -- the schedule ----------------------------------------------------------------------

    async def run(self) -> None:
        """Apply each fault when the enabled clock reaches it."""
        pending = list(self.faults)
        while pending:
            await asyncio.sleep(TICK_S)
            if self.enabled:
                self.clock_s += TICK_S
            while pending and pending[0].at_s <= self.clock_s:
                self.inject(pending.pop(0))

    def inject(self, fault: Fault) -> Fired:
        """Apply ``fault`` now (the schedule calls this; tests may too)."""
        peer = self._peers[fault.peer]
        fired = Fired(time.time(), fault, False, "")
        self.fired.append(fired)
        self.applied[fault.kind] += 1
        if fault.kind == "drop":
            if peer.links:
                n = len(peer.links)
                for link in list(peer.links):
                    link.abort()
                peer.links.clear()
                self._effect(fired, f"aborted {n} connection(s)")
            else:
                fired.detail = "armed: drops the next connection"
                peer.drop_next = fired
        elif fault.kind == "stall":
            loop = asyncio.get_running_loop()
            peer.stalled_until = max(peer.stalled_until, loop.time() + fault.stall_s)
            peer.stall = fired
            fired.detail = f"holding bytes {fault.stall_s:.2f} s"
        else:
            fired.detail = "armed: the next answer"
            peer.corrupts.append(fired)
        return fired

    def _effect(self, fired: Fired, detail: str) -> None:
        if not fired.effective:
            fired.effective = True
            self.effective[fired.fault.kind] += 1
        fired.detail = detail

    # -- forwarding ------------------------------------------------------------------------

    async def _handle(self, peer: _Peer, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            ur, uw = await asyncio.wait_for(asyncio.open_connection(*peer.upstream), 5.0)
        except OSError:  # refused, or the 5 s timeout (a TimeoutError, an OSError)
            w.transport.abort()
            return
        link = _Link(w, uw)
        peer.links.add(link)
        tasks: list[asyncio.Task[None]] = []
        try:
            tasks += [
                asyncio.create_task(self._pump(peer, link, r, uw, to_client=False)),
                asyncio.create_task(self._pump(peer, link, ur, w, to_client=True)),
            ]
            self._tasks.update(tasks)
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            peer.links.discard(link)
            link.close()
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._tasks.difference_update(tasks)

    async def _pump(
        self,
        peer: _Peer,
        link: _Link,
        r: asyncio.StreamReader,
        w: asyncio.StreamWriter,
        *,
        to_client: bool,
    ) -> None:
        loop = asyncio.get_running_loop()
        try:
            while chunk := await r.read(CHUNK):
                if peer.drop_next is not None:
                    fired, peer.drop_next = peer.drop_next, None
                    self._effect(fired, "aborted a new connection on its first bytes")
                    link.abort()
                    return
                hold = peer.stalled_until - loop.time()
                if hold > 0:
                    if peer.stall is not None:
                        self._effect(peer.stall, f"held bytes {peer.stall.fault.stall_s:.2f} s")
                    await asyncio.sleep(hold)
                if to_client and peer.corrupts:
                    fired = peer.corrupts.pop(0)
                    data = bytearray(chunk)
                    k = fired.fault.byte % len(data)
                    data[k] ^= fired.fault.mask
                    chunk = bytes(data)
                    self._effect(fired, f"flipped byte {k} of {len(data)} (xor {fired.fault.mask})")
                w.write(chunk)
                await w.drain()
        except (ConnectionError, OSError):
            return

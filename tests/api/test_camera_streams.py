"""MJPEG viewers share one feed (``api/frame_feed.py``): with several streams open the frames
are made once for all of them, not once a viewer, and past ``max_camera_streams`` another
stream gets a 503 naming the setting."""

from __future__ import annotations

import threading
from collections.abc import Callable

import httpx
import pytest

import api.routers.cell as cell_routes
from api.deps import ServiceDep

from .support import Running

VIEWERS = 6
PARTS = 4  # parts each viewer reads


def _read_parts(client: httpx.Client, count: int, got: list[int]) -> None:
    with client.stream("GET", "/api/v1/cell/camera.mjpg") as stream:
        assert stream.status_code == 200
        seen = b""
        for chunk in stream.iter_bytes():
            seen += chunk
            if seen.count(b"Content-Type: image/jpeg") >= count + 1:
                break
    got.append(seen.count(b"Content-Type: image/jpeg"))


def test_many_viewers_share_one_frame_each_period(
    make_server: Callable[..., Running], monkeypatch: pytest.MonkeyPatch
) -> None:
    server = make_server(one_process=True, mjpeg_fps=10.0)
    frames = 0
    real = cell_routes._frame

    def counted(service: ServiceDep) -> tuple[bytes, dict[str, str]]:
        nonlocal frames
        frames += 1
        return real(service)

    monkeypatch.setattr(cell_routes, "_frame", counted)
    got: list[int] = []
    clients = [server.new_client() for _ in range(VIEWERS)]
    threads = [threading.Thread(target=_read_parts, args=(c, PARTS, got)) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    for c in clients:
        c.close()
    assert len(got) == VIEWERS
    assert all(n >= PARTS for n in got)
    delivered = sum(got)
    # one capture, overlay and encode per part made, whoever reads it: far fewer frames
    # made than parts delivered (one a viewer would make them equal)
    assert frames * 2 < delivered, (frames, delivered)


def test_a_stream_past_the_cap_is_refused_naming_the_setting(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(one_process=True, max_camera_streams=2)
    first, second = server.new_client(), server.new_client()
    with (
        first.stream("GET", "/api/v1/cell/camera.mjpg") as a,
        second.stream("GET", "/api/v1/cell/camera.mjpg") as b,
    ):
        parts_a, parts_b = a.iter_bytes(), b.iter_bytes()  # held: both keep streaming
        next(parts_a)
        next(parts_b)
        with server.client.stream("GET", "/api/v1/cell/camera.mjpg") as r:
            assert r.status_code == 503  # (an accepted stream would be 200 and endless)
            assert "setting max_camera_streams" in r.read().decode()
            assert "retry-after" in r.headers
    first.close()
    second.close()

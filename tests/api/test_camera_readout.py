"""The camera panel's offset readout belongs to the frame it is shown with: the readout of
``X-Offset-Mm`` changes with the image, never before it (it did: the numbers were written
when the headers came, the frame shown once decoded, so during a pick the panel's offset
and the overlay's disagreed). Chromium is served two known frames in turn, each with its
own offset; every painted frame of the page is checked."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
from playwright.sync_api import Route

from .browser import needs_chromium, open_page
from .support import Running

FRAMES = [
    # width, offset: a large frame takes a while to decode, where a readout could run ahead
    (1600, "1.000,2.000", "1.000 mm"),
    (1200, "3.000,4.000", "3.000 mm"),
]


def _jpeg(width: int) -> bytes:
    rng = np.random.default_rng(width)
    image = rng.integers(0, 255, (width * 3 // 4, width, 3), dtype=np.uint8)  # noise: big JPEG
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


@needs_chromium
def test_the_offset_readout_changes_with_its_frame(server: Running) -> None:
    bodies = [(_jpeg(w), off) for w, off, _ in FRAMES]
    turn = itertools.cycle(range(len(bodies)))
    served = 0

    def camera(route: Route) -> None:
        nonlocal served
        body, offset = bodies[next(turn)]
        served += 1
        route.fulfill(
            status=200,
            body=body,
            headers={"Content-Type": "image/jpeg", "X-Offset-Mm": offset, "X-Yaw-Deg": "0.50"},
        )

    with open_page("about:blank") as d:
        page = d.page
        page.route("**/api/v1/cell/camera.jpg", camera)
        page.goto(server.url + "/")
        # every painted frame: the image's width and the readout beside it
        seen = page.evaluate(
            """async (want) => {
              const img = document.querySelector("#cam-img");
              const x = document.querySelector("#off-x");
              const seen = [];
              const widths = new Set();
              while (widths.size < 2 || seen.length < want) {
                await new Promise((r) => requestAnimationFrame(r));
                if (img.naturalWidth && x.textContent.endsWith(" mm")) {
                  seen.push([img.naturalWidth, x.textContent]);
                  widths.add(img.naturalWidth);
                }
              }
              return seen;
            }""",
            300,
        )
        assert d.errors == []
    readout = {w: text for w, _, text in FRAMES}
    wrong = [(w, text) for w, text in seen if readout[w] != text]
    assert {w for w, _ in seen} == set(readout)
    assert wrong == [], f"{len(wrong)} of {len(seen)} painted frames show another frame's offset"
    assert served >= 3

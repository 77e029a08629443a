"""The renderer's looks: the default renders as before, each other part does what it says."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from perception.camera import CameraConfig
from sim.eif_look import LEGO_COLOURS, LOOKS, OTHER_CELL_LOOK, Look, lego_colour, random_look
from sim.eif_render import RenderedFrame, render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

CAMERA = CameraConfig()
BRICK = SceneBrick("2x4", 20, 20, rot=90, colour=BRICK_COLOURS["blue"])
DEFAULT_SHA256 = "80b9dc8297053c5bcc8725f80b2dbfa19679871fbc9929a1dcb72408c7b3a2c4"
"""The frame ``frame()`` as the renderer before looks drew it (same code path, same bytes)."""


def frame(look: Look | None = None, dx: float = 0.0) -> RenderedFrame:
    x, y = BRICK.pair_midpoint_mm(1)
    return render(EifScene((BRICK,)), ToolView(x + dx, y, yaw_deg=2.0, seed=3), CAMERA, look)


def test_the_default_look_is_the_renderers_own() -> None:
    a, b = frame(), frame(Look())
    np.testing.assert_array_equal(a.image, b.image)
    assert Look().is_default
    digest = hashlib.sha256(a.image.tobytes()).hexdigest()
    assert digest == DEFAULT_SHA256, digest


def test_led_colour_scales_each_channel() -> None:
    base = frame().image.astype(float)
    warm = frame(Look(led_bgr=(0.5, 1.0, 1.0))).image.astype(float)
    dark = (base[..., 0] > 40) & (base[..., 0] < 200)
    ratio = warm[..., 0][dark].sum() / base[..., 0][dark].sum()
    assert ratio == pytest.approx(0.5, abs=0.03)
    np.testing.assert_allclose(warm[..., 1], base[..., 1], atol=0)


def test_gloss_scales_the_led_reflection_only() -> None:
    base = frame()
    assert base.reflection is not None
    matte = frame(Look(gloss=0.0))
    glossy = frame(Look(gloss=2.0))
    u, v = (round(c) for c in base.reflection.centre_px)
    patch = np.s_[v - 25 : v + 26, u - 25 : u + 26]
    m, b, g = (f.image[patch].astype(float).mean() for f in (matte, base, glossy))
    assert m < b < g
    # the change is the ring's: far from it (past its glare) the frame barely moves
    change = np.abs(matte.image.astype(float) - base.image).mean(axis=2)
    vv, uu = np.mgrid[0 : change.shape[0], 0 : change.shape[1]]
    far = np.hypot(uu - u, vv - v) > 150
    assert change[patch].mean() > 10 * change[far].mean()


def test_ambient_lights_the_walls() -> None:
    base = frame().image.astype(float)
    more = frame(Look(ambient=3.0)).image.astype(float)
    assert more.mean() > base.mean()


def test_random_looks_are_seeded_and_varied() -> None:
    a = random_look(np.random.default_rng(5))
    assert a == random_look(np.random.default_rng(5))
    rng = np.random.default_rng(6)
    looks = [random_look(rng) for _ in range(40)]
    reds = [look.led_bgr[2] / look.led_bgr[0] for look in looks]
    assert min(reds) < 0.8 < 1.25 < max(reds)  # cool and warm LEDs both drawn
    assert min(look.gloss for look in looks) < 0.6 < 1.5 < max(look.gloss for look in looks)
    colours = {lego_colour(rng) for _ in range(60)}
    assert len(colours) == 60
    assert len(LEGO_COLOURS) >= 15


def test_a_bad_look_is_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        Look(led_bgr=(1.0, 0.0, 1.0))


def test_the_other_cells_bore_plastic_and_dots_are_what_it_says() -> None:
    base = frame()
    dark = frame(Look(bore=0.3))
    opening = base.opening
    assert dark.image[~opening].mean() < 0.5 * base.image[~opening].mean()
    inner = cv2.erode(opening.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
    np.testing.assert_array_equal(dark.image[inner], base.image[inner])  # the scene as it was
    vivid = frame(Look(saturation=1.7)).image.astype(float)
    chroma = np.ptp(vivid[opening], axis=1).mean()
    assert chroma > 1.3 * np.ptp(base.image[opening].astype(float), axis=1).mean()
    assert base.reflection is not None
    u, v = (round(c) for c in base.reflection.centre_px)
    patch = np.s_[v - 25 : v + 26, u - 25 : u + 26]
    dots = frame(Look(dots=2.5)).image[patch].astype(float)
    assert dots.max(axis=2).mean() > base.image[patch].astype(float).max(axis=2).mean()
    assert not OTHER_CELL_LOOK.is_default
    assert LOOKS["default"] == Look()
    with pytest.raises(ValueError, match="positive"):
        Look(bore=-1.0)

"""How a rendered EiF frame looks: the LED's colour and brightness, surface gloss, colours.

``Look()`` is the renderer's default look (the one every simulated cell and experiment
renders with: ``sim.eif_render.render`` is bit-identical to the renderer without looks for
it). ``random_look`` draws another from a seeded generator, so that training frames and
robustness benchmarks have no single look: an LED of another colour temperature and
brightness, a camera of another exposure, glossier or more matte plastic. ``lego_colour``
draws a brick or plate colour from ``LEGO_COLOURS`` with a little albedo spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.eif_scene import BRICK_COLOURS, PLATE_GREEN, PLATE_GREY, Bgr

LEGO_COLOURS: dict[str, Bgr] = {
    **BRICK_COLOURS,
    "plate_grey": PLATE_GREY,
    "plate_green": PLATE_GREEN,
    "orange": (20, 120, 240),
    "tan": (130, 180, 215),
    "dark_red": (30, 30, 130),
    "lime": (40, 200, 170),
    "dark_blue": (90, 50, 20),
    "medium_blue": (210, 150, 90),
    "light_bluish_grey": (165, 165, 160),
    "dark_bluish_grey": (105, 100, 95),
    "reddish_brown": (30, 50, 95),
    "dark_tan": (95, 130, 150),
}
"""BGR albedos of the common LEGO colours (as the endoscope sees them under a neutral LED):
the renderer's ``BRICK_COLOURS`` and plate colours, then other frequent part colours."""

LED_KELVIN = (3000.0, 8000.0)
"""Colour temperatures ``random_look`` draws the LED from (the default is neutral)."""
LED_BRIGHTNESS = (0.6, 1.6)
GLOSS = (0.3, 2.5)
AMBIENT_GAIN = (0.5, 2.0)
COLOUR_SPREAD = 0.12
"""Relative spread (each channel, uniform) of ``lego_colour`` around the listed albedo."""


@dataclass(frozen=True)
class Look:
    """The render's lighting and camera look; the defaults are the renderer's own.

    ``led_bgr``: gain of each colour channel of everything the LED lights (its colour and
    brightness; the whole scene and the tool's bore); ``gloss``: gain of the specular LED
    reflections and glare on flat tops; ``ambient``: gain of the light that reaches the
    walls and faces turned away from the LED.
    """

    led_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gloss: float = 1.0
    ambient: float = 1.0
    bore: float = 1.0
    """Gain of the tool's bore and interface parts (below 1: a darker bore)."""
    saturation: float = 1.0
    """Chroma of the lit scene about its grey (above 1: saturated plastic)."""
    dots: float = 1.0
    """Gain of the LED ring's dots mirrored in the flat tops (above 1: dots that stand out)."""

    def __post_init__(self) -> None:
        if (
            min(self.led_bgr) <= 0
            or min(self.gloss, self.ambient, self.bore, self.saturation, self.dots) < 0
        ):
            raise ValueError(f"a look needs positive LED gains and gloss, not {self}")

    @property
    def is_default(self) -> bool:
        return self == Look()


OTHER_CELL_LOOK = Look(
    led_bgr=(0.85, 1.0, 1.2), gloss=1.6, ambient=0.6, bore=0.3, saturation=1.7, dots=2.5
)
"""Another cell's camera, as the issue's second recording looked: a dark bore around the
knobs, saturated plastic, the LED ring's dots standing out, a warmer LED. Its tool is also
nearer the knobs (``OTHER_CELL_PEEK_HEIGHT_MM``): the simulated cell's ``look: other-cell``."""
OTHER_CELL_PEEK_HEIGHT_MM = 21.0
"""That cell's camera height above the knob tops at a peek: 1.19x nearer than 25 mm (the
recording's 1.36x, 18.4 mm, leaves the simulated tool's bore too little of a pair to read
for any model)."""
LOOKS: dict[str, Look] = {"default": Look(), "other-cell": OTHER_CELL_LOOK}
"""The looks a simulated cell can be configured with (``SimConfig.look``)."""


def led_colour(kelvin: float) -> tuple[float, float, float]:
    """Relative BGR gains of an LED of ``kelvin`` against a 5500 K neutral (mean 1).

    A linear tilt in log space between blue and red, about 25 % per channel from 5500 to
    3000 K: the white balance a camera fixed for one LED sees from another.
    """
    t = float(np.log(kelvin / 5500.0))
    gains = np.exp(np.array([0.5, 0.0, -0.5]) * t * 1.6)
    gains /= gains.mean()
    return (float(gains[0]), float(gains[1]), float(gains[2]))


def random_look(rng: np.random.Generator) -> Look:
    """A look drawn from ``rng``: LED temperature in ``LED_KELVIN`` (log-uniform) and
    brightness in ``LED_BRIGHTNESS``, gloss in ``GLOSS`` and ambient in ``AMBIENT_GAIN``
    (log-uniform each)."""
    kelvin = float(np.exp(rng.uniform(*np.log(LED_KELVIN))))
    brightness = float(np.exp(rng.uniform(*np.log(LED_BRIGHTNESS))))
    b, g, r = led_colour(kelvin)
    return Look(
        led_bgr=(b * brightness, g * brightness, r * brightness),
        gloss=float(np.exp(rng.uniform(*np.log(GLOSS)))),
        ambient=float(np.exp(rng.uniform(*np.log(AMBIENT_GAIN)))),
    )


def lego_colour(rng: np.random.Generator) -> Bgr:
    """One of ``LEGO_COLOURS`` (uniform), each channel spread by up to ``COLOUR_SPREAD``."""
    names = list(LEGO_COLOURS)
    base = np.array(LEGO_COLOURS[names[int(rng.integers(len(names)))]], float)
    spread = base * (1 + rng.uniform(-COLOUR_SPREAD, COLOUR_SPREAD, 3))
    b, g, r = (int(c) for c in np.clip(np.round(spread), 0, 255))
    return (b, g, r)

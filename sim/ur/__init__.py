"""The simulated Universal Robots controller, split as the driver side (``drivers.ur``) is:
``controller`` (the state the three protocols share), ``dashboard``, ``secondary``, ``rtde``
(one server per protocol), ``motion`` (the TCP's straight-line segments) and ``server``
(``UrServer``: the three listeners around one controller, what ``sim.cell`` starts)."""

from sim.ur.server import UrServer

__all__ = ["UrServer"]

"""eif-exec: an assembly executive for robotic LEGO assembly with an Eye-in-Finger tool."""

__version__ = "0.1.0"

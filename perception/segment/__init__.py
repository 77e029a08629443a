"""Knob instance segmentation: one interface, several backends chosen by config."""

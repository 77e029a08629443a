"""The composition tier: the cell config, the device registry and ``open_cell``."""

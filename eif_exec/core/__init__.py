"""The kernel: errors, geometry, bricks, YAML with positions, model loading (none of ours)."""

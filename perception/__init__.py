"""perception: placeholder package; filled in by later issues."""

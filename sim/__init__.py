"""The simulated cell: one world behind the real protocols, its renderer, the experiments."""

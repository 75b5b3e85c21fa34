"""Training and evaluation of the networks, and the metrics (offline only)."""

"""rosa.robots."""

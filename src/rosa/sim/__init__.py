"""rosa.sim."""

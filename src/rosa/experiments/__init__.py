"""rosa.experiments."""

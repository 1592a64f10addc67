"""rosa.serve."""

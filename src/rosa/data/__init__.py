"""rosa.data."""

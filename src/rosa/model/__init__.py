"""rosa.model."""

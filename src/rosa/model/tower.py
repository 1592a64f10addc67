"""Coordinate-keeping vision tower registered with transformers Auto classes (model stage)."""

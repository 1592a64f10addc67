"""Gymnasium registration of rosa/<Task>-v0 (filled in by the sim stage)."""

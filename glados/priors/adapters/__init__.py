"""Adapters for real models; each loads weights from a local path only."""

"""Geometry: matching, two-view relations, depth alignment, global alignment."""

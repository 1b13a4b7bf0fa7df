"""Fitting Gaussians to views: ``fit`` (the photometric fit every stage runs, its frames,
bounds and densification) over ``adam`` (the optimiser, per-parameter state that survives
pruning and splitting).
"""

"""Frozen reference implementations the tests compare the single-source cores against."""

"""Offboard position control (seed 000 eq. 56-60, seed 003 eq. 8-9) and reference trajectories."""

"""Offboard attitude control (seed 000 eq. 61-67)."""

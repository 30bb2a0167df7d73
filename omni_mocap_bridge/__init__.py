"""Motion capture in: clients for real systems, the Luenberger observer and latency prediction (seed 000 §VI-A)."""

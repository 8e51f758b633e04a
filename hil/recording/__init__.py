"""Streaming measurement: a ring the loop fills, a writer thread draining it to MF4, triggered
captures, and conversion of MF4 recordings to CSV/NPZ (see each module)."""

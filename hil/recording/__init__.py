"""Streaming measurement: a ring the loop fills, a writer (a process fed through shared
memory, or a thread) draining it to MF4, triggered captures, and conversion of MF4 recordings
to CSV/NPZ (see each module)."""

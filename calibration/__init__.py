"""Per-participant calibration: the profiles it writes, and how it measures them.

The skeleton from a range-of-motion take, audio levels and bleed, the clap latency check.
"""

"""Per-participant calibration: skeleton from a range-of-motion take, audio levels and bleed, the clap latency check, profiles."""

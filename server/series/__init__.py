"""Series of runs on the rig: a grid of settings or a tune of one key (docs/series.md)."""

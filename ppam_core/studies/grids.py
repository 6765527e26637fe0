"""The studies' default grids, in a module that imports nothing: the CLI's help text shows them
without loading the simulator (numba) at every `ppam` start."""

# ppam study sweep (Figure 4.8)
DEFAULT_FREQUENCIES_HZ = (1.5, 1.75, 2.0, 2.25)
DEFAULT_PS_RANGE_NM = (6.0, 52.0, 1.0)  # start, stop (included), step

# ppam study rig-experiments (Table 4.5)
TABLE_4_5_FREQUENCIES_HZ = (1.5, 1.75, 2.0)
PS_RANGE_NM = (6.0, 40.0, 1.0)  # the rig's range of p_s (L1520)

"""The `ppam` command line: one module per command group, text tables."""

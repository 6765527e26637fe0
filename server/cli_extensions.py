"""Registry of further `ppam` subcommands (studies, rig, dashboard), each added by its issue."""

REGISTER: list = []

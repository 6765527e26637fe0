"""Registry of further `ppam` subcommands (studies, rig, dashboard), each added by its issue."""

REGISTER: list = []
from server.cli_study import register as _study; REGISTER.append(_study)  # noqa: E402, E702, I001
from server.cli_rig import register as _rig; REGISTER.append(_rig)  # noqa: E402, E702, I001
from server.cli_serve import register as _serve; REGISTER.append(_serve)  # noqa: E402, E702, I001

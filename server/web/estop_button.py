"""The emergency stop of every dashboard page: a fixed button above everything else on the page
(it never scrolls away), posting straight to the rig process's e-stop listener
(server/control/estop_listener.py) with the page's session cookie."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

BUTTON_HTML = Path(__file__).resolve().parent / "static" / "estop.html"


def with_estop_button(page: str | bytes, estop_url: str | None, more: str = "") -> str:
    """`page` with the button (and `more`, the page's own additions) first in its <body>: on screen
    as soon as the page's head has arrived, before the browser has read (and run) the rest, viser's
    2.5 MB client included. `estop_url` None: the button posts to /api/estop only (the rig process
    has not named its listener yet)."""
    text = page.decode() if isinstance(page, bytes) else page
    port = urlsplit(estop_url).port if estop_url else None
    snippet = BUTTON_HTML.read_text().replace("{{ESTOP_PORT}}", str(port or 0)) + more
    body = text.find("<body")
    at = text.find(">", body) + 1 if body >= 0 else -1
    return snippet + text if at <= 0 else text[:at] + snippet + text[at:]

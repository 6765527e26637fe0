"""`ppam serve`: the dashboard service on one public port (DESIGN.md, "ppam serve")."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from server.cli.common import data_dir, load_truth, truth_option
from server.control.deadman import DEADMAN_RANGE_S, DEFAULT_DEADMAN_S
from server.datadir import claim_data_dir
from server.heap import freeze_loaded_heap
from server.web.listen_socket import bound_port, listen_sockets

if TYPE_CHECKING:  # FastAPI: only `ppam serve` pays its import
    from server.web.auth import OperatorToken


def cmd_serve(args: argparse.Namespace) -> int:
    data = data_dir(args.data)
    owner = claim_data_dir(data)  # first: a directory in use is refused at once
    sockets = []
    try:
        sockets = listen_sockets(args.host, args.port)  # then a port in use, before the rig process starts
        if args.port == 0:  # any free port: the one bound, and any free one for the e-stop listener too
            args.port = bound_port(sockets)
            args.estop_port = 0 if args.estop_port is None else args.estop_port
        wp, token = _start(args, data, owner)
    except BaseException:
        owner.release()
        for sock in sockets:
            sock.close()
        raise
    from server.web.uvicorn_server import run_server

    try:
        host_shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        print(f"PPAM Lab dashboard ({args.backend} rig): open http://{host_shown}:{args.port}/", flush=True)
        print(f"Operator token: {token_line(token, data)}", flush=True)
        print(f"Emergency stop for scripts: POST {wp.client.estop_url} with 'Authorization: Bearer <token>'",
              flush=True)
        print(f"API docs: http://{host_shown}:{args.port}/docs   rig process pid {wp.client.pid}", flush=True)
        if wp.foxglove is not None:
            print(f"Live telemetry for Foxglove / PlotJuggler (Foxglove WebSocket protocol, read-only, no login): "
                  f"{wp.foxglove.url}", flush=True)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _stopped(wp.client.request_safe_stop))
        freeze_loaded_heap()
        run_server(wp.app, args.host, args.port, wp.client.request_safe_stop, sockets)
    except ServiceStopped as stop:
        print(f"ppam serve: {signal.Signals(stop.signum).name}: shutting down (a run in progress ended aborted)",
              file=sys.stderr, flush=True)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)  # a second Ctrl-C must not cut the shutdown short
        wp.close()
    return 0


def token_line(token: OperatorToken, data: Path) -> str:
    """The token itself only when it was just generated: afterwards it sits in a 0600 file and
    does not belong in logs and terminal scrollback."""
    if token.source == "env":
        return "from PPAM_TOKEN"
    if token.source == "generated":
        return f"{token.value} (generated into {data / 'token'})"
    return f"in {data / 'token'}"


def _start(args: argparse.Namespace, data: Path, owner):
    from server.web.auth import check_bind, resolve_token  # FastAPI: only this command pays its import
    from server.web.telemetry_hub import max_viewers_from_env

    truth = load_truth(args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    token = resolve_token(data)
    check_bind(args.host, token)
    max_viewers_from_env()  # a bad PPAM_MAX_VIEWERS is a ValueError: one line, exit 2
    from server.web.process import build_web_process  # after the checks: a bad setting is refused before this import

    return build_web_process(data, args.backend, token, owner=owner, bind_host=args.host, truth=truth, port=args.port,
                             estop_port=args.estop_port, deadman_s=args.deadman_s,
                             foxglove_port=args.foxglove_port), token


class ServiceStopped(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _stopped(safe_stop: Callable[[], None]) -> Callable[[int, object], None]:
    """The handler of SIGTERM/SIGINT outside uvicorn's own (before it starts, and after its
    graceful stop: uvicorn re-raises the signal it caught once it has restored the previous
    handler, which was the default: die at once, no run ended, the controller left to notice its
    parent gone, the queues' semaphores leaked). The rig goes safe at once; the exception makes
    `wp.close()` stop the controller."""

    def handler(signum: int, frame: object) -> None:
        safe_stop()
        raise ServiceStopped(signum)

    return handler


def register(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("serve", help="the web dashboard and HTTP API, with the rig process")
    p.add_argument("--backend", choices=("sim", "nidaq"), default="sim", help="rig backend (default: sim)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; others need PPAM_TOKEN)")
    p.add_argument("--port", type=int, default=8000,
                   help="public port (default 8000; 0 = any free port, printed, and the e-stop listener on any free one)")
    p.add_argument("--data", default=None, help="data directory: runs, config, token (default $PPAM_DATA or ./data)")
    p.add_argument("--estop-port", type=int, default=None,
                   help="the rig process's e-stop listener (default: --port + 1; 0 = any free port; "
                        "GET /api/health names it as estop_url)")
    p.add_argument("--deadman-s", type=deadman_seconds, default=DEFAULT_DEADMAN_S,
                   help=f"a run or procedure ends aborted (web_lost) when this process's event loop stops "
                        f"beating for this long (default {DEFAULT_DEADMAN_S:g} s; "
                        f"{DEADMAN_RANGE_S[0]:g}-{DEADMAN_RANGE_S[1]:g})")
    p.add_argument("--foxglove-port", type=port_number, default=None, metavar="N",
                   help="also stream the live telemetry over Foxglove's WebSocket protocol on this port, on --host "
                        "(read-only, no login; for Foxglove or PlotJuggler; 0 = any free port; default: off)")
    truth_option(p)
    p.set_defaults(func=cmd_serve)


def port_number(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text}: expected a port number 0-65535")
    return value


def deadman_seconds(text: str) -> float:
    lo, hi = DEADMAN_RANGE_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"--deadman-s = {text}: allowed {lo:g}-{hi:g} s")
    return value

"""`ppam serve`: the dashboard service on one public port (DESIGN.md, "ppam serve")."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from server.cli.main import data_dir
from server.cli.rig import load_truth, truth_option
from server.datadir import claim_data_dir
from server.heap import freeze_loaded_heap

GRACEFUL_S = 5.0  # open websockets (telemetry, dashboard) get this long to close on shutdown
# An idle keep-alive connection is kept this long: past the 5 s after which httpx (and most
# clients' pools) stop reusing one, with room for a stalled loop. At uvicorn's default, also
# 5 s, a client's request could cross the server's close and be reset (seen on a loaded host).
KEEP_ALIVE_S = 20.0


def cmd_serve(args: argparse.Namespace) -> int:
    data = data_dir(args.data)
    owner = claim_data_dir(data)  # first: a directory in use is refused at once
    try:
        wp, token = _start(args, data, owner)
    except BaseException:
        owner.release()
        raise
    import uvicorn

    try:
        host_shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        where = {"env": "from PPAM_TOKEN", "file": f"from {data / 'token'}",
                 "generated": f"generated into {data / 'token'}"}[token.source]
        print(f"PPAM Lab dashboard ({args.backend} rig): open http://{host_shown}:{args.port}/", flush=True)
        if token.source == "env":
            print(f"Operator token: {where}", flush=True)
        else:
            print(f"Operator token ({where}): {token.value}", flush=True)
        print(f"API docs: http://{host_shown}:{args.port}/docs   rig process pid {wp.client.pid}", flush=True)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, _stopped)
        freeze_loaded_heap()
        # httptools (C) instead of h11 (pure Python) parses HTTP: the API and hostile-client tests
        # used ~7 % less CPU (measured). asyncio's loop, not uvloop: no gain measured, and libuv
        # runs due timers before reading, so on a stalled loop the keep-alive timeout closed a
        # connection whose next request had already arrived (a client saw "disconnected").
        uvicorn.run(wp.app, host=args.host, port=args.port, log_level="warning", ws_max_size=64 * 1024 * 1024,
                    loop="asyncio", http="httptools",
                    proxy_headers=False, server_header=False, timeout_graceful_shutdown=GRACEFUL_S,
                    timeout_keep_alive=KEEP_ALIVE_S,
                    ws_per_message_deflate=False)  # telemetry is small and frequent: compression costs more than it saves
    except ServiceStopped as stop:
        print(f"ppam serve: {signal.Signals(stop.signum).name}: shutting down (a run in progress ends aborted)",
              file=sys.stderr, flush=True)
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)  # a second Ctrl-C must not cut the shutdown short
        wp.close()
    return 0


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

    return build_web_process(data, args.backend, token, owner=owner, bind_host=args.host, truth=truth), token


class ServiceStopped(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _stopped(signum: int, frame: object) -> None:
    """SIGTERM/SIGINT after uvicorn's graceful stop: uvicorn re-raises the signal it caught once it
    has restored the previous handler, which was the default (die at once: no run ended, the
    controller left to notice its parent gone, the queues' semaphores leaked). This handler turns
    it into an exception, so `wp.close()` ends the run (`shutdown` event) and stops the controller."""
    raise ServiceStopped(signum)


def register(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("serve", help="the web dashboard and HTTP API, with the rig process")
    p.add_argument("--backend", choices=("sim", "nidaq"), default="sim", help="rig backend (default: sim)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; others need PPAM_TOKEN)")
    p.add_argument("--port", type=int, default=8000, help="public port (default 8000)")
    p.add_argument("--data", default=None, help="data directory: runs, config, token (default $PPAM_DATA or ./data)")
    truth_option(p)
    p.set_defaults(func=cmd_serve)

"""`ppam serve`: the dashboard service on one public port (DESIGN.md, "ppam serve")."""

from __future__ import annotations

import argparse
import logging

from server.cli.main import data_dir
from server.web.auth import check_bind, resolve_token


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.web.process import build_web_process

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    data = data_dir(args.data)
    token = resolve_token(data)
    check_bind(args.host, token)
    wp = build_web_process(data, args.backend, token)
    try:
        host_shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        where = {"env": "from PPAM_TOKEN", "file": f"from {data / 'token'}",
                 "generated": f"generated into {data / 'token'}"}[token.source]
        print(f"PPAM Lab dashboard ({args.backend} rig): open http://{host_shown}:{args.port}/", flush=True)
        if token.source == "env":
            print(f"Operator token: {where}", flush=True)
        else:
            print(f"Operator token ({where}): {token.value}", flush=True)
        print(f"API docs: http://{host_shown}:{args.port}/docs   controller pid {wp.client.pid}", flush=True)
        uvicorn.run(wp.app, host=args.host, port=args.port, log_level="warning", ws_max_size=64 * 1024 * 1024,
                    proxy_headers=False, server_header=False,
                    ws_per_message_deflate=False)  # telemetry is small and frequent: compression costs more than it saves
    finally:
        wp.close()
    return 0


def register(sub: argparse._SubParsersAction, common) -> None:
    p = sub.add_parser("serve", help="the web dashboard and HTTP API, with the controller process")
    p.add_argument("--backend", choices=("sim", "nidaq"), default="sim", help="rig backend (default: sim)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1; others need PPAM_TOKEN)")
    p.add_argument("--port", type=int, default=8000, help="public port (default 8000)")
    p.add_argument("--data", default=None, help="data directory: runs, config, token (default $PPAM_DATA or ./data)")
    p.set_defaults(func=cmd_serve)

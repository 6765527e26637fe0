"""The public port, bound by `ppam serve` before anything starts: a port that cannot be had is
refused in one line (StartRefused, exit 2) before the rig process exists, instead of uvicorn's
bind error after the banner has printed a URL that never answers; uvicorn serves the sockets."""

from __future__ import annotations

import socket

from server.datadir import StartRefused


def listen_sockets(host: str, port: int) -> list[socket.socket]:
    """One bound socket per address `host` resolves to (as asyncio's create_server binds them),
    with SO_REUSEADDR as uvicorn sets it; uvicorn's create_server calls listen(). `port` 0: any
    free port, the same on every address (`bound_port`)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise StartRefused(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    sockets: list[socket.socket] = []
    try:
        for family, kind, proto, _, address in dict.fromkeys(infos):
            sock = socket.socket(family, kind, proto)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            if port == 0 and len(sockets) > 1:  # every address on the one port the first was given
                address = (address[0], sockets[0].getsockname()[1], *address[2:])
            sock.bind(address)
    except OSError as exc:
        for sock in sockets:
            sock.close()
        raise StartRefused(f"cannot listen on {host}:{port} ({exc.strerror or exc}): "
                           f"pass --port N") from None
    return sockets


def bound_port(sockets: list[socket.socket]) -> int:
    return sockets[0].getsockname()[1]

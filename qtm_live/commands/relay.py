"""`qtm-live relay --redis URL`: serve the WebSocket stream and dashboard from Redis Streams."""

from __future__ import annotations

import argparse
import asyncio

from qtm_live.commands._args import listen_port, positive_int
from qtm_live.errors import QtmLiveError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "relay", help="serve the stream/dashboard from a Redis feed written by `run --redis`"
    )
    p.add_argument("--redis", required=True, metavar="URL", help="redis://host:port")
    p.add_argument("--prefix", default="qtm-live", help="stream key prefix")
    p.add_argument("--ws-host", default="127.0.0.1")
    p.add_argument("--ws-port", type=listen_port, default=8765)
    p.add_argument("--max-clients", type=positive_int, default=32, help="WebSocket clients at once")
    p.add_argument("--token")
    p.add_argument("--allow-origin", action="append", default=[])
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.app import StreamServer
    from server.relay import RedisRelay

    async def main() -> None:
        server = StreamServer(
            args.ws_host,
            args.ws_port,
            token=args.token,
            allowed_origins=tuple(args.allow_origin),
            max_clients=args.max_clients,
        )
        try:
            await server.start()
        except OSError as exc:
            raise QtmLiveError(
                f"cannot listen on {args.ws_host}:{args.ws_port}: {exc.strerror or exc}"
            ) from None
        print(f"dashboard: {server.url}  (relaying {args.redis})", flush=True)
        try:
            await RedisRelay(args.redis, server, prefix=args.prefix).run()
        finally:
            await server.close()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
    return 0

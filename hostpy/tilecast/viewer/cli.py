"""`tilecast view VOL`: preprocess (or load the cached index), then serve the page until Ctrl-C."""
from __future__ import annotations

from ..errors import RenderOptionError


def main(args, load, progress):
    """Run `tilecast view` for parsed `args`; load() reads the volume (after the cheap checks)."""
    try:
        import aiohttp  # noqa: F401
        import simplejpeg  # noqa: F401
    except ImportError as e:
        raise RenderOptionError(f"tilecast view needs the 'view' extra ({e.name} is missing): "
                                f"pip install 'tilecast[view]'") from None
    if not 0 <= args.port <= 65535:
        raise RenderOptionError(f"--port must lie in [0, 65535], got {args.port}")
    if args.port:
        _check_listen(args.host, args.port)         # before preprocessing, which can take minutes
    from ..options import DEFAULT_SUBCUBE
    from .engine import Engine
    from .server import serve
    extra = []
    if args.background is not None:
        extra += ["--background", repr(args.background)]
    if args.subcube != DEFAULT_SUBCUBE:
        extra += ["--subcube", str(args.subcube)]
    engine = Engine(load(), args.volume, device=args.device, cache=not args.no_cache,
                    subcube=args.subcube, progress=progress, cli_extra=extra)
    try:
        serve(engine, host=args.host, port=args.port, open_browser=args.open)
    except OSError as e:
        raise _listen_error(args.host, args.port, e) from None


def _listen_error(host, port, e):
    return RenderOptionError(f"cannot listen on {host}:{port}: {e.strerror or e}; choose another --port "
                             f"(0: any free one) or --host")


def _check_listen(host, port):
    """RenderOptionError now if host:port cannot be bound (taken, or not an address of this machine)."""
    import socket
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        with socket.socket(infos[0][0], socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(infos[0][4])
    except OSError as e:
        raise _listen_error(host, port, e) from None

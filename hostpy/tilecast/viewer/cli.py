"""`tilecast view VOL`: preprocess (or load the cached index), then serve the page until Ctrl-C."""
from __future__ import annotations

from ..errors import RenderOptionError


def main(args, volume, progress):
    try:
        import aiohttp  # noqa: F401
        import simplejpeg  # noqa: F401
    except ImportError as e:
        raise RenderOptionError(f"tilecast view needs the 'view' extra ({e.name} is missing): "
                                f"pip install 'tilecast[view]'") from None
    if not 0 <= args.port <= 65535:
        raise RenderOptionError(f"--port must lie in [0, 65535], got {args.port}")
    from ..options import DEFAULT_SUBCUBE
    from .engine import Engine
    from .server import serve
    extra = []
    if args.background is not None:
        extra += ["--background", repr(args.background)]
    if args.subcube != DEFAULT_SUBCUBE:
        extra += ["--subcube", str(args.subcube)]
    engine = Engine(volume, args.volume, device=args.device, cache=not args.no_cache,
                    subcube=args.subcube, progress=progress, cli_extra=extra)
    try:
        serve(engine, host=args.host, port=args.port, open_browser=args.open)
    except OSError as e:
        raise RenderOptionError(f"cannot listen on {args.host}:{args.port}: {e.strerror or e}; choose another "
                                f"--port (0: any free one) or --host") from None

"""The viewer's web server (aiohttp): the page and its static files, the websocket of the message
protocol (viewer.session) and a PNG endpoint, all behind a random token in the URL, as Jupyter's
server does, so that other local users cannot drive it. Binds 127.0.0.1 unless told otherwise."""
from __future__ import annotations

import asyncio
import hmac
import json
import secrets
import sys
from importlib import resources

from aiohttp import WSCloseCode, WSMsgType, web

from ..errors import TilecastError
from .session import MAX_MESSAGE, Session, pack, parse_message

STATIC = {"viewer.js": "text/javascript", "viewer.css": "text/css"}
SESSIONS = web.AppKey("sessions", set)   # the open websocket sessions (tests check none is left)
SOCKETS = web.AppKey("sockets", set)
SEND_TIMEOUT = 30.0            # seconds a frame may take to go out before the client counts as gone


def static_text(name):
    return resources.files("tilecast.viewer").joinpath("static", name).read_text(encoding="utf-8")


def _token_ok(request, token):
    given = request.query.get("token") or request.headers.get("X-Tilecast-Token") or ""
    return hmac.compare_digest(given.encode(), token.encode())


def make_app(engine, token):
    """The aiohttp Application serving `engine` to clients that present `token`."""
    files = {name: static_text(name) for name in (*STATIC, "index.html")}

    @web.middleware
    async def require_token(request, handler):
        if not _token_ok(request, token):
            return web.Response(status=403, text="tilecast view: a valid ?token= is required (see the URL the "
                                                 "server printed)\n")
        return await handler(request)

    async def index(request):
        html = files["index.html"].replace("{{TOKEN}}", token)
        return web.Response(text=html, content_type="text/html",
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer",
                                     "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; "
                                                                "connect-src 'self' ws: wss:"})

    async def static(request):
        name = request.match_info["name"]
        if name not in STATIC:             # a fixed set of names: no path from the request reaches the disk
            raise web.HTTPNotFound()
        return web.Response(text=files[name], content_type=STATIC[name])

    async def websocket(request):
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE)
        await ws.prepare(request)
        loop = asyncio.get_running_loop()
        outbox = asyncio.Queue()

        def send(header, payload):         # any thread: hand over to the event loop
            loop.call_soon_threadsafe(outbox.put_nowait, (header, payload))

        session = Session(engine, send)
        sender = asyncio.create_task(_sender(ws, outbox))
        request.app[SESSIONS].add(session)
        request.app[SOCKETS].add(ws)
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    session.receive(msg.data)
                elif msg.type == WSMsgType.BINARY:
                    session.error("binary messages are not part of the protocol (send JSON text)")
                elif msg.type == WSMsgType.ERROR:
                    break
        finally:
            session.close()
            request.app[SESSIONS].discard(session)
            request.app[SOCKETS].discard(ws)
            sender.cancel()
        return ws

    async def png(request):
        """POST {camera, options, tf}: the frame as `tilecast render` writes it (image/png)."""
        try:
            body = await request.read()
            msg = parse_message(json.dumps({"type": "png", **_object(body)}))
            tf = msg.pop("tf", None)
        except TilecastError as e:
            return web.json_response({"type": "error", "request": "png", "message": str(e)}, status=400)
        loop = asyncio.get_running_loop()
        done = loop.create_future()

        def send(header, payload):
            loop.call_soon_threadsafe(lambda: done.done() or done.set_result((header, payload)))

        session = Session(engine, send)
        try:
            if tf is not None:
                session.receive({"type": "tf", "spec": tf})
                header, payload = await done
                if header.get("type") == "error":
                    return web.json_response(header, status=400)
                done = loop.create_future()
            session.receive(msg)
            header, payload = await done
        finally:
            session.close()
        if header.get("type") == "error":
            return web.json_response(header, status=400)
        return web.Response(body=payload, content_type="image/png")

    app = web.Application(middlewares=[require_token], client_max_size=MAX_MESSAGE)
    app[SESSIONS] = set()
    app[SOCKETS] = set()

    async def close_sockets(app):           # else shutting down waits for every open page to leave
        for ws in list(app[SOCKETS]):
            await ws.close(code=WSCloseCode.GOING_AWAY, message=b"tilecast view is shutting down")

    app.on_shutdown.append(close_sockets)
    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/ws", websocket)
    app.router.add_post("/png", png)
    return app


def _object(body):
    try:
        obj = json.loads(body or b"{}")
    except (ValueError, RecursionError) as e:
        raise TilecastError(f"request body is not JSON: {str(e)[:200]}") from None
    if not isinstance(obj, dict):
        raise TilecastError("request body must be a JSON object {camera, options, tf}")
    obj.pop("type", None)
    return obj


async def _sender(ws, outbox):
    """Sends what the session produced, in order; of several frames waiting, only the newest goes."""
    try:
        while True:
            items = [await outbox.get()]
            while not outbox.empty():
                items.append(outbox.get_nowait())
            frames = [i for i, (h, _) in enumerate(items) if h.get("kind") == "frame"]
            for i, (header, payload) in enumerate(items):
                if frames and i in frames[:-1]:
                    continue
                if payload is None:
                    await asyncio.wait_for(ws.send_str(json.dumps(header)), SEND_TIMEOUT)
                else:
                    await asyncio.wait_for(ws.send_bytes(pack(header, payload)), SEND_TIMEOUT)
    except (ConnectionError, RuntimeError, asyncio.TimeoutError):
        await ws.close()                   # gone, or too slow to take frames: let it reconnect


def url_for(host, port, token):
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/?token={token}"


class Server:
    """The viewer served from a thread of its own: start() returns the URL once it listens, stop()
    shuts it down (the Engine is the caller's). serve() runs one in the foreground."""

    def __init__(self, engine, host="127.0.0.1", port=0, token=None):
        self.engine, self.host, self.port = engine, host, port
        self.token = token or secrets.token_urlsafe(24)
        self.url = self.app = None
        self._loop = self._stopped = None
        self._thread = None

    async def _main(self, started):
        self.app = make_app(self.engine, self.token)
        runner = web.AppRunner(self.app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        await site.start()
        self.port = runner.addresses[0][1]
        self.url = url_for(self.host, self.port, self.token)
        self._loop, self._stopped = asyncio.get_running_loop(), asyncio.Event()
        started()
        try:
            await self._stopped.wait()
        finally:
            await runner.cleanup()

    def run(self, started=lambda: None):
        asyncio.run(self._main(started))

    def start(self, timeout=30):
        import threading
        up = threading.Event()
        failed = []

        def target():
            try:
                self.run(up.set)
            except BaseException as e:     # e.g. the port is taken: report it to start()
                failed.append(e)
                up.set()

        self._thread = threading.Thread(target=target, name="tilecast-viewer-server", daemon=True)
        self._thread.start()
        up.wait(timeout)
        if failed:
            raise failed[0]
        return self.url

    def stop(self):
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(timeout=30)


def serve(engine, host="127.0.0.1", port=0, open_browser=False, token=None):
    """Run the viewer until interrupted, printing its URL (port 0: a free one)."""
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"tilecast view: warning: listening on {host}, not only on this machine: anyone who can reach "
              f"it and has the URL (with its token) can drive the viewer", file=sys.stderr)
    server = Server(engine, host, port, token)

    def started():
        print(f"tilecast view: {server.url}", flush=True)
        if open_browser:
            import webbrowser
            webbrowser.open(server.url)

    try:
        server.run(started)
    except KeyboardInterrupt:
        pass
    finally:
        engine.close()

"""tilecast view's server and protocol without a browser (aiohttp's client): the token, frames equal
to the Renderer's, TF edits in the next frame, latest-wins slots, hostile messages, clients that
vanish mid-frame, two clients at once, the PNG endpoint, and the command line a view prints
rendering the same pixels through `tilecast render`."""
from __future__ import annotations

import asyncio
import io
import json
import shlex
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp", reason="tilecast view needs the 'view' extra (aiohttp)")
simplejpeg = pytest.importorskip("simplejpeg", reason="tilecast view needs the 'view' extra (simplejpeg)")

import tilecast as tc  # noqa: E402
from tilecast import procedural  # noqa: E402
from tilecast.viewer.engine import Engine  # noqa: E402
from tilecast.viewer.server import SESSIONS, Server  # noqa: E402

from conftest import device_spec  # noqa: E402

BOX_TF = {"density_range": [0, 255], "gradient_range": [0, 80],
          "widgets": [{"type": "box", "density": [120, 255], "opacity": 0.6, "color": [1.0, 0.6, 0.2]}]}
GAUSS_TF = {"density_range": [0, 255], "gradient_range": [0, 80],
            "widgets": [{"type": "gaussian", "center": [60, 30], "width": [30, 20], "opacity": 0.5,
                         "color": [0.2, 0.5, 1.0]}]}


def png_pixels(blob):
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(blob)).convert("RGB"))


def unpack(data):
    n = struct.unpack(">I", data[:4])[0]
    return json.loads(data[4:4 + n]), data[4 + n:]


class Client:
    """A websocket client of the viewer: send(obj) and recv() -> (header, payload or None)."""

    def __init__(self, ws):
        self.ws = ws

    async def send(self, obj):
        await self.ws.send_str(obj if isinstance(obj, str) else json.dumps(obj))

    async def recv(self, timeout=60):
        msg = await asyncio.wait_for(self.ws.receive(), timeout)
        if msg.type == aiohttp.WSMsgType.TEXT:
            return json.loads(msg.data), None
        if msg.type == aiohttp.WSMsgType.BINARY:
            return unpack(msg.data)
        return {"closed": msg.type, "code": self.ws.close_code, "data": msg.data}, None

    async def until(self, pred, timeout=60):
        """Messages up to and including the first for which pred(header) holds."""
        seen = []
        deadline = time.monotonic() + timeout
        while True:
            h, p = await self.recv(max(deadline - time.monotonic(), 0.01))
            seen.append((h, p))
            if "closed" in h or pred(h):
                return seen


def ws_url(url):
    return url.replace("http://", "ws://").replace("/?token=", "/ws?token=")


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 240))


@pytest.fixture(scope="module")
def volume_file(tmp_path_factory):
    """A small uint8 shell volume written as .npy, so that `tilecast render` can read it too."""
    path = tmp_path_factory.mktemp("viewer") / "shell.npy"
    np.save(path, procedural.spherical_shell(40).data)
    return path


@pytest.fixture(scope="module")
def viewer(volume_file):
    vol = tc.load(volume_file)
    engine = Engine(vol, volume_file, device=device_spec())
    server = Server(engine)
    server.start()
    yield server
    server.stop()
    engine.close()


@pytest.fixture(scope="module")
def reference_renderer(volume_file):
    """An independent Renderer of the same file (what `tilecast render` builds)."""
    return tc.Renderer(tc.load(volume_file), device=device_spec())


def cam(size=48, **kw):
    return {"width": size, "height": size, **kw}


async def connect(session, url):
    return Client(await session.ws_connect(ws_url(url), max_msg_size=0))


# ----------------------------------------------------------------------------- token and pages

def test_token_required(viewer):
    base = viewer.url.split("?")[0]

    async def go():
        async with aiohttp.ClientSession() as s:
            for url in (base, base + "?token=wrong", base + "static/viewer.js", base + "ws", base + "ws?token=x"):
                async with s.get(url) as r:
                    assert r.status == 403, url
            async with s.post(base + "png", data="{}") as r:
                assert r.status == 403
            async with s.get(viewer.url) as r:
                assert r.status == 200 and viewer.token in await r.text()
            async with s.get(base + f"static/viewer.js?token={viewer.token}") as r:
                assert r.status == 200 and "export function mount" in await r.text()
            async with s.get(base + f"static/..%2Fsession.py?token={viewer.token}") as r:
                assert r.status == 404
    run(go())


def test_cli_binds_localhost_and_warns_for_other_hosts(volume_file, tmp_path):
    """`tilecast view` prints a URL with a token on 127.0.0.1 by default; another --host warns."""
    env_cmd = [sys.executable, "-m", "tilecast", "view", str(volume_file), "--port", "0", "-q"]
    for extra, host, warned in (([], "127.0.0.1", False), (["--host", "0.0.0.0"], "0.0.0.0", True)):
        p = subprocess.Popen(env_cmd + extra, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = p.stdout.readline()
            assert line.startswith(f"tilecast view: http://{host}:"), line
            assert "?token=" in line and len(line.split("token=")[1].strip()) >= 24
            url = line.split(": ", 1)[1].strip().replace("0.0.0.0", "127.0.0.1")

            async def get():
                async with aiohttp.ClientSession() as s:
                    async with s.get(url) as r:
                        return r.status
            assert run(get()) == 200
        finally:
            p.terminate()
            _, err = p.communicate(timeout=30)
        assert ("warning: listening on 0.0.0.0" in err) == warned, err


def test_cli_errors_before_preprocessing(volume_file, tmp_path, capsys):
    """Exit 2 with a message naming the problem: a missing volume, a port out of range, a port in
    use (found before the volume is preprocessed)."""
    import socket
    from tilecast.cli import main
    assert main(["view", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err
    assert main(["view", str(volume_file), "--port", "70000"]) == 2
    assert "--port must lie in [0, 65535], got 70000" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(volume_file), "--port", str(port), "--no-cache"]) == 2
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


# ----------------------------------------------------------------------------- frames

def test_frames_equal_the_renderer(viewer, reference_renderer):
    """A frame's JPEG is the Renderer's image (within JPEG's loss); its PNG is the image exactly,
    and a TF edit shows up in the next frame."""
    tf_box = tc.TransferFunction.from_spec(BOX_TF)
    tf_gauss = tc.TransferFunction.from_spec(GAUSS_TF)
    camera = tc.Camera.paper_view(reference_renderer.volume, 30, 60, "far", 64, 64)

    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            got = {}
            for name, spec in (("box", BOX_TF), ("gauss", GAUSS_TF)):
                await c.send({"type": "tf", "id": 1, "spec": spec})
                await c.send({"type": "render", "id": 2, "camera": cam(64, zenith=30, azimuth=60)})
                await c.send({"type": "png", "id": 3, "camera": cam(64, zenith=30, azimuth=60)})
                msgs = await c.until(lambda h: h.get("kind") == "png")
                kinds = [h.get("kind") for h, _ in msgs]
                assert kinds == ["overlay", "frame", "png"], msgs
                got[name] = (msgs[1], msgs[2][1])
            return got

    got = run(go())
    for name, tf in (("box", tf_box), ("gauss", tf_gauss)):
        (header, jpeg), png = got[name]
        want = reference_renderer.render(tf, camera).to_uint8()
        assert np.array_equal(png_pixels(png), want), name
        decoded = simplejpeg.decode_jpeg(jpeg, colorspace="RGB")
        assert decoded.shape == want.shape
        assert np.abs(decoded.astype(int) - want).mean() < 3.0, name
        assert header["stats"]["compositions"] > 0 and header["camera"]["zenith"] == 30
    assert not np.array_equal(png_pixels(got["box"][1]), png_pixels(got["gauss"][1]))


def test_coarse_preview_has_fewer_pixels(viewer):
    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            await c.send({"type": "render", "id": 1, "camera": cam(128), "coarse": True})
            return (await c.until(lambda h: h.get("kind") == "frame"))[-1]
    header, jpeg = run(go())
    assert header["coarse"] and header["width"] == header["height"] < 128
    assert simplejpeg.decode_jpeg(jpeg).shape[:2] == (header["height"], header["width"])


def test_newer_requests_supersede_waiting_ones(viewer):
    """40 renders sent at once: the worker takes the first, the rest replace each other in the slot,
    so a couple of frames come back and the last is the newest request (a queue would send 40)."""
    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            for i in range(1, 41):
                await c.send({"type": "render", "id": i, "camera": cam(192, azimuth=float(i))})
            return await c.until(lambda h: h.get("id") == 40)
    msgs = run(go())
    frames = [h["id"] for h, _ in msgs if h.get("kind") == "frame"]
    assert frames[-1] == 40 and len(frames) <= 4, frames


# ----------------------------------------------------------------------------- hostile messages

HOSTILE = [
    ({"type": "launch_missiles"}, "unknown message type"),
    ("not json at all", "not valid JSON"),
    ("[1, 2, 3]", "must be a JSON object"),
    ('{"type": "render", "id": 1, "camera": {"zenith": NaN}}', "not a JSON number"),
    ('{"type": "render", "id": 1, "camera": {"azimuth": Infinity}}', "not a JSON number"),
    ({"type": "render", "id": 1, "camera": {"zenith": "NaN"}}, "camera.zenith must be a finite number"),
    ({"type": "render", "id": 1, "camera": {"target": [1, 2]}}, "camera.target"),
    ({"type": "render", "id": 1, "camera": {"width": 100000, "height": 100000}}, "camera.width"),
    ({"type": "render", "id": 1, "camera": {"width": 10 ** 30}}, "camera.width"),
    ({"type": "render", "id": 1, "camera": {"height": -1}}, "camera.height"),
    ({"type": "render", "id": 1, "camera": {"width": 64.5}}, "camera.width"),
    ({"type": "render", "id": 1, "camera": {"width": True}}, "camera.width"),
    ({"type": "render", "id": 1, "camera": {"fov": 0}}, "fov"),
    ({"type": "render", "id": 1, "camera": {"distance": -3}}, "distance"),
    ({"type": "render", "id": 1, "camera": {"eye": [0, 0, 0]}}, "unknown field 'eye'"),
    ({"type": "render", "id": 1, "camera": [], "options": {}}, "camera must be an object"),
    ({"type": "render", "id": "x"}, "id must be"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"k": -1}}, "k must be an integer in"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"k": 10 ** 9}}, "k must be an integer in"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"step": 0}}, "step must be a positive number"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"step": 1e-9}}, "samples from the eye"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"ert": 2}}, "ert"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"blend": "xray"}}, "options.blend"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"shading": True, "blend": "mip"}}, "shading applies"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"jitter": -5}}, "options.jitter"),
    ({"type": "render", "id": 1, "camera": cam(), "options": {"lanes": 8}}, "unknown field 'lanes'"),
    ({"type": "render", "id": 1, "camera": cam(), "extra": 1}, "unknown field 'extra'"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"crop": [5, 1, 0, 9, 0, 9]}}, "inverted box"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"crop": [0, 1]}}, "region.crop must be 6 numbers"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"crop": [0, 1, 0, 1, 0, True]}}, "region.crop[5]"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"clip": [[1, 2, 3, 0, 0, 0]]}}, "normal"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"clip": [[1, 2, 3, 0, 0, 1]] * 7}}, "at most 6 planes"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"clip": "all"}}, "region.clip must be a list"),
    ({"type": "render", "id": 1, "camera": cam(), "region": {"box": 1}}, "unknown field 'box'"),
    ({"type": "tf", "id": 1, "spec": "box"}, "tf must be a JSON object"),
    ({"type": "tf", "id": 1, "spec": {**BOX_TF, "widgets": [{**BOX_TF["widgets"][0], "opacity": 2}]}},
     "widgets[0].opacity"),
    ({"type": "tf", "id": 1, "spec": {"density_range": [0, 1], "gradient_range": [0, 1], "table_file": "/etc/passwd"}},
     "table_file"),
    ({"type": "tf", "id": 1, "spec": {"density_range": [0, 1], "gradient_range": [0, 1], "bins": [4096, 4096],
                                      "widgets": [{"type": "box", "density": [0, 1], "opacity": 1}]}}, "bins"),
    ({"type": "preset", "id": 1, "name": "../../etc"}, "unknown name"),
    ("[" * 100000 + "]" * 100000, "not valid JSON"),
]


def test_hostile_messages_get_error_replies(viewer):
    """Each bad message gets an error naming what is wrong; the same connection then still renders."""
    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            replies = []
            for msg, _ in HOSTILE:
                await c.send(msg)
                replies.append((await c.until(lambda h: h.get("type") == "error"))[-1][0])
            await c.ws.send_bytes(np.random.default_rng(0).bytes(1 << 20))
            replies.append((await c.until(lambda h: h.get("type") == "error"))[-1][0])
            await c.send({"type": "render", "id": 99, "camera": cam()})
            last = (await c.until(lambda h: h.get("kind") == "frame"))[-1][0]
            return replies, last
    replies, last = run(go())
    for (msg, expect), reply in zip(HOSTILE, replies):
        assert expect in reply["message"], (msg if isinstance(msg, dict) else msg[:60], reply)
    assert "binary messages" in replies[-1]["message"]
    assert last["id"] == 99


def test_ten_megabytes_of_garbage(viewer):
    """10 MB in one message: the websocket closes with 1009 (message too big) and the server goes on
    serving this client again and others."""
    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            try:
                await c.ws.send_str("x" * (10 << 20))
            except ConnectionError:        # the server may close before the last bytes went out
                pass
            h, _ = await c.recv()
            assert h.get("closed") == aiohttp.WSMsgType.CLOSE and h["data"] == 1009, h   # message too big
            c2 = await connect(s, viewer.url)
            await c2.send({"type": "render", "id": 5, "camera": cam()})
            return (await c2.until(lambda h: h.get("kind") == "frame"))[-1][0]
    assert run(go())["id"] == 5


def test_client_vanishing_mid_frame_costs_nothing(viewer):
    """A client that asks for a large frame and goes at once: its waiting jobs are dropped, its
    session is gone, and the next client is served."""
    async def go():
        async with aiohttp.ClientSession() as s:
            for _ in range(3):
                c = await connect(s, viewer.url)
                await c.send({"type": "render", "id": 1, "camera": cam(512)})
                await c.send({"type": "png", "id": 2, "camera": cam(512)})
                await c.ws.close()
            c = await connect(s, viewer.url)
            await c.send({"type": "render", "id": 7, "camera": cam()})
            header = (await c.until(lambda h: h.get("kind") == "frame"))[-1][0]
            await c.ws.close()
            return header
    assert run(go())["id"] == 7
    deadline = time.monotonic() + 30
    while (viewer.app[SESSIONS] or viewer.engine._pending) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not viewer.app[SESSIONS] and not viewer.engine._pending


def test_two_clients_at_once(viewer, reference_renderer):
    """Two clients with their own TF, camera and options render at the same time; each gets its own
    frames, and each PNG is the Renderer's image of that client's view."""
    views = [(BOX_TF, {"zenith": 20.0, "azimuth": 10.0}, {"k": 70}),
             (GAUSS_TF, {"zenith": 70.0, "azimuth": 200.0}, {"k": 0, "step": 1.0})]

    async def client(s, spec, camera, options):
        c = await connect(s, viewer.url)
        await c.send({"type": "tf", "id": 1, "spec": spec})
        for i in range(2, 6):
            await c.send({"type": "render", "id": i, "camera": cam(64, **camera), "options": options})
            await asyncio.sleep(0.01)
        await c.send({"type": "png", "id": 9, "camera": cam(64, **camera), "options": options})
        return await c.until(lambda h: h.get("kind") == "png")

    async def go():
        async with aiohttp.ClientSession() as s:
            return await asyncio.gather(*(client(s, *v) for v in views))

    results = run(go())
    for (spec, camera, options), msgs in zip(views, results):
        frames = [h for h, _ in msgs if h.get("kind") == "frame"]
        assert frames and frames[-1]["id"] == 5 and frames[-1]["camera"]["zenith"] == camera["zenith"]
        assert frames[-1]["options"]["k"] == options["k"]
        r = reference_renderer if options == {"k": 70} else tc.Renderer(reference_renderer.volume, device=device_spec(),
                                                                         **options)
        want = r.render(tc.TransferFunction.from_spec(spec),
                        tc.Camera.paper_view(r.volume, camera["zenith"], camera["azimuth"], "far", 64, 64)).to_uint8()
        assert np.array_equal(png_pixels(msgs[-1][1]), want)


async def _png_of(viewer, body):
    async with aiohttp.ClientSession() as s:
        async with s.post(viewer.url.split("?")[0] + f"png?token={viewer.token}", json=body) as r:
            assert r.status == 200, await r.text()
            return await r.read()


def test_png_endpoint(viewer, reference_renderer):
    base = viewer.url.split("?")[0]
    body = {"camera": cam(40, zenith=50.0), "options": {"ert": 0.9}, "tf": BOX_TF}

    async def go():
        async with aiohttp.ClientSession() as s:
            async with s.post(base + f"png?token={viewer.token}", json=body) as r:
                ok = (r.status, r.content_type, await r.read())
            async with s.post(base + f"png?token={viewer.token}", json={**body, "tf": {"widgets": 1}}) as r:
                bad = (r.status, await r.json())
            async with s.post(base + f"png?token={viewer.token}", data=b"\xff" * 1000) as r:
                garbage = r.status
            return ok, bad, garbage
    (status, ctype, blob), bad, garbage = run(go())
    assert status == 200 and ctype == "image/png"
    r = tc.Renderer(reference_renderer.volume, ert=0.9, device=device_spec())
    want = r.render(tc.TransferFunction.from_spec(BOX_TF),
                    tc.Camera.paper_view(r.volume, 50.0, 102.0, "far", 40, 40)).to_uint8()
    assert np.array_equal(png_pixels(blob), want)
    assert bad[0] == 400 and "density_range" in bad[1]["message"]
    assert garbage == 400


# ----------------------------------------------------------------------------- the command line

COMMAND_CASES = {
    "panned": (cam(56, zenith=33.25, azimuth=281.5, distance=71.123456789, target=[21.5, 17.25, 20.0], fov=27.5),
               {"k": 12, "step": 0.75, "ert": 0.95, "jitter": 7}),
    "mip close": (cam(48, zenith=75, azimuth=12, distance="close"), {"blend": "mip"}),
    "preintegrated": (cam(40, zenith=15, azimuth=102), {"preintegrated": True, "step": 1.5}),
    "shaded": (cam(40, zenith=45, azimuth=12), {"shading": True, "k": 0}),
    "cut open": (cam(48, zenith=60, azimuth=30), {},
                 {"crop": [2.5, 30.25, 0, 39, 4, 35.5], "clip": [[19.5, 19.5, 21.75, 0, 0, -1], [10, 10, 10, 1, 1, 0]]}),
}


@pytest.mark.parametrize("case", sorted(COMMAND_CASES))
def test_command_line_renders_the_same_pixels(viewer, volume_file, tmp_path, case):
    """The command line in a frame's header, run with the TF saved, writes the PNG the viewer sends,
    pixel for pixel; for the panned view, that is also the Renderer's image with the camera written
    out here from the paper's convention (eye around the box centre, moved with the target)."""
    from tilecast.cli import main
    camera, options, *region = COMMAND_CASES[case]
    view = {"camera": camera, "options": options, **({"region": region[0]} if region else {})}

    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            await c.send({"type": "tf", "id": 1, "spec": GAUSS_TF})
            await c.send({"type": "render", "id": 2, **view})
            await c.send({"type": "png", "id": 3, **view})
            return await c.until(lambda h: h.get("kind") in ("png", "error"))
    msgs = run(go())
    assert msgs[-1][0].get("kind") == "png", msgs[-1][0]
    header = next(h for h, _ in msgs if h.get("kind") == "frame")
    png = msgs[-1][1]
    (tmp_path / "tilecast-tf.json").write_text(json.dumps(GAUSS_TF))
    argv = shlex.split(header["command"])
    assert argv[:2] == ["tilecast", "render"]
    out = tmp_path / "cli.png"
    argv[-1] = str(out)
    argv[argv.index("--tf") + 1] = str(tmp_path / "tilecast-tf.json")
    assert main(argv[1:]) == 0
    assert np.array_equal(png_pixels(out.read_bytes()), png_pixels(png))
    if region:
        assert "--crop" in argv and argv.count("--clip") == 2
        full = png_pixels(run(_png_of(viewer, {"camera": camera, "options": options, "tf": GAUSS_TF})))
        assert not np.array_equal(full, png_pixels(png)), "the cut changes nothing"
    if case != "panned":
        return
    assert "--target" in argv and "--jitter" in argv
    vol = tc.load(volume_file)
    centre = vol.extent_xyz / 2
    phi, theta = np.radians(33.25), np.radians(281.5)
    eye = centre + 71.123456789 * np.array([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), np.cos(phi)])
    target = np.array([21.5, 17.25, 20.0])
    r = tc.Renderer(vol, k=12, step=0.75, ert=0.95, jitter=7, device=device_spec())
    want = r.render(tc.TransferFunction.from_spec(GAUSS_TF),
                    tc.Camera(eye + (target - centre), target, (0, 0, 1), 27.5, 56, 56)).to_uint8()
    assert np.array_equal(png_pixels(png), want)


def test_presets(viewer):
    """Every preset is a specification `tilecast render --tf` reads; the two automatic ones hold the
    automatic TFs' tables exactly (float32 written as its shortest decimal)."""
    from tilecast.viewer.presets import NAMES

    async def go():
        async with aiohttp.ClientSession() as s:
            c = await connect(s, viewer.url)
            out = {}
            for name in NAMES:
                await c.send({"type": "preset", "id": 1, "name": name})
                out[name] = (await c.until(lambda h: h.get("type") == "preset"))[-1][0]["spec"]
            return out
    specs = run(go())
    index = viewer.engine.index
    for name, spec in specs.items():
        tf = tc.TransferFunction.from_spec(json.loads(json.dumps(spec)))
        assert tf.table[..., 3].max() > 0, name
        if name in ("boundary", "ramp"):
            auto = tc.auto_transfer_function(index, name)
            assert np.array_equal(tf.table, auto.table) and tf.density_range == auto.density_range, name
    assert {w["type"] for w in specs["triangles"]["widgets"]} == {"triangle"}
    assert {w["type"] for w in specs["gaussians"]["widgets"]} == {"gaussian"}

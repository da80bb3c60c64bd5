"""tilecast.show(volume) in Jupyter: the viewer's page as an anywidget, speaking the same message
protocol (viewer.session) over the widget's comm instead of a websocket, to the same render worker
(viewer.engine). The front end is viewer/static/viewer.js (its default export)."""
from __future__ import annotations

from pathlib import Path

from ..errors import RenderOptionError

STATIC = Path(__file__).with_name("static")


def _widget_class():
    try:
        import anywidget
        import traitlets
    except ImportError as e:
        raise RenderOptionError(f"tilecast.show needs the 'notebook' extra ({e.name} is missing): "
                                f"pip install 'tilecast[notebook]'") from None

    class Viewer(anywidget.AnyWidget):
        """An orbitable view of a volume with the 2-D TF editor; `engine` renders, `session` is this
        widget's client state. Messages in either direction are those of viewer.session."""
        _esm = STATIC / "viewer.js"
        _css = STATIC / "viewer.css"
        size = traitlets.Int(384).tag(sync=True)

        def __init__(self, engine, size=384, owns_engine=False, **kwargs):
            super().__init__(size=size, **kwargs)
            from .session import Session
            self.engine, self._owns_engine = engine, owns_engine
            self.session = Session(engine, self._send_message)
            self.on_msg(self._on_message)

        def _send_message(self, header, payload):
            # Called from the render thread too: ipykernel's comm sends are safe from any thread.
            self.send(header, None if payload is None else [bytes(payload)])

        def _on_message(self, widget, content, buffers):
            self.session.receive(content if isinstance(content, dict) else {"type": None})

        def close(self):
            self.session.close()
            if self._owns_engine:          # made by show() for this widget: its render thread goes too
                self.engine.close()
            super().close()

    return Viewer


def show(volume, size=384, device=None, cache=True, subcube=None):
    """An interactive view of `volume` (a tc.Volume, or a path tc.load reads) in a Jupyter notebook:
    drag to orbit, wheel to zoom, shift-drag to pan, TF presets and widgets over the histogram.
    Preprocesses once (or loads the cached index), as tc.Renderer does."""
    from ..io import load
    from .engine import Engine
    name = "VOL"
    if isinstance(volume, (str, Path)):
        name, volume = str(volume), load(volume)
    engine = Engine(volume, name, device=device, cache=cache, subcube=subcube)
    return _widget_class()(engine, size=size, owns_engine=True)

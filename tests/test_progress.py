"""Progress bars: drawn on a terminal, never when quiet or when stderr is not a terminal, and the
wrapped loops (hashing, preprocessing, cache writing, classification) see every step."""
import io

import numpy as np

import tilecast as tc
from tilecast.progress import progress_bar
from tilecast.preprocess import build_index


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_no_bar_when_quiet_or_not_a_terminal():
    assert progress_bar(quiet=True, stream=FakeTerminal()) is None
    assert progress_bar(quiet=False, stream=io.StringIO()) is None
    assert progress_bar(quiet=False, stream=FakeTerminal()) is not None


def test_bars_cover_the_long_loops(tmp_path):
    seen = []

    def recording(iterable, description, total=None):
        items = list(iterable)
        seen.append((description, len(items), total))
        return items

    data = np.random.default_rng(0).integers(0, 255, (20, 12, 9)).astype(np.uint8)
    build_index(tc.Volume(data), cache_dir=tmp_path, progress=recording)
    names = [d for d, _, _ in seen]
    assert names == ["hashing", "preprocessing", "writing index cache"]
    assert all(n == total for _, n, total in seen)


def test_bar_text_goes_to_the_terminal_stream():
    term = FakeTerminal()
    bar = progress_bar(stream=term)
    assert list(bar(range(3), "preprocessing", 3)) == [0, 1, 2]
    assert "preprocessing" in term.getvalue()

"""Host/kernel struct twins: kernels/layout.h and kernels/layout_probe.cl are generated from
hostpy/tilecast/layouts.py and must be what it writes now; the probe reports sizeof and every field
offset of the C structs as the OpenCL compiler lays them out, which must equal the numpy dtypes."""
import re

import numpy as np
import pytest

from conftest import device_spec
from tilecast import clrt
from tilecast import layouts, selftest
from tilecast.layouts import BLOCK_DTYPE, DTYPES, FRAME_DTYPE, N_COUNTERS


@pytest.mark.parametrize("name", list(layouts.KERNEL_FILES))
def test_generated_kernel_files_in_sync(name):
    """kernels/layout.h and layout_probe.cl are what `python -m tilecast.layouts` writes from the
    field lists (run it after changing them)."""
    text = (clrt.kernel_dir() / name).read_text()
    assert text == layouts.KERNEL_FILES[name](), f"kernels/{name} is stale: run python -m tilecast.layouts"


def test_write_kernel_files(tmp_path):
    assert sorted(layouts.write_kernel_files(tmp_path)) == sorted(layouts.KERNEL_FILES)
    assert layouts.write_kernel_files(tmp_path) == []           # in sync: nothing rewritten
    (tmp_path / "layout.h").write_text("stale")
    assert layouts.write_kernel_files(tmp_path) == ["layout.h"]


def probe_plan():
    return selftest.probe_plan(clrt.kernel_dir())


C_TYPES = {"int": np.dtype(np.int32), "float": np.dtype(np.float32), "uint": np.dtype(np.uint32),
           "short": np.dtype(np.int16), "ushort": np.dtype(np.uint16), "char": np.dtype(np.int8),
           "uchar": np.dtype(np.uint8), "long": np.dtype(np.int64), "ulong": np.dtype(np.uint64),
           "double": np.dtype(np.float64)}


def header_fields(struct):
    """(C type, name, array shape) of each field of a typedef'd struct in layout.h, in order."""
    src = (clrt.kernel_dir() / "layout.h").read_text()
    m = re.search(r"typedef struct \{([^{}]*)\}\s*" + struct + r"\s*;", src)
    assert m, struct
    body = re.sub(r"//[^\n]*", "", m.group(1))
    out = []
    for f in re.finditer(r"\b(\w+)\s+(\w+)\s*(?:\[\s*(\d+)\s*\])?\s*;", body):
        out.append((f.group(1), f.group(2), (int(f.group(3)),) if f.group(3) else ()))
    return out


@pytest.fixture(scope="module")
def probed():
    try:
        rt = clrt.Runtime(device_spec())
    except Exception as e:  # pragma: no cover - the project ships PoCL
        pytest.skip(f"no OpenCL device: {e}")
    plan, values, overrun = selftest.run_layout_probe(rt)
    assert not overrun, "probe wrote more values than its source lists"
    return plan, values


def test_probe_covers_every_field():
    plan = probe_plan()
    for struct, dt in DTYPES.items():
        probed_fields = [p[2] for p in plan if p[0] == "offset" and p[1] == struct]
        assert ("sizeof", struct) in plan
        assert probed_fields == list(dt.names), (struct, probed_fields, dt.names)
        fields = header_fields(struct)
        assert [f[1] for f in fields] == list(dt.names), struct
        for ctype, name, shape in fields:               # same scalar type and array length
            sub = dt.fields[name][0]
            assert C_TYPES[ctype] == sub.base and shape == sub.shape, (struct, name, ctype, shape, sub)


@pytest.mark.parametrize("struct", list(DTYPES))
def test_sizes_and_offsets_match(probed, struct):
    plan, values = probed
    dt = DTYPES[struct]
    seen = 0
    for item, v in zip(plan, values):
        if item[1] != struct:
            continue
        seen += 1
        if item[0] == "sizeof":
            assert v == dt.itemsize, (struct, int(v), dt.itemsize)
        else:
            assert v == dt.fields[item[2]][1], (struct, item[2], int(v), dt.fields[item[2]][1])
    assert seen == len(dt.names) + 1


def test_field_types_are_4_byte_scalars():
    """The C twins use only int and float (and arrays of them): numpy must agree on kinds."""
    for dt in DTYPES.values():
        for name in dt.names:
            base = dt.fields[name][0].base
            assert base in (np.dtype(np.int32), np.dtype(np.float32)), (name, base)
    assert FRAME_DTYPE.fields["eye"][0].base == np.float32
    assert BLOCK_DTYPE.fields["lo"][0].shape == (3,)


def test_counter_count_matches_header():
    src = (clrt.kernel_dir() / "layout.h").read_text()
    m = re.search(r"#define\s+N_COUNTERS\s+(\d+)", src)
    assert m
    assert int(m.group(1)) == N_COUNTERS
    names = layouts.COUNTER_FIELDS + layouts.GROUP_COUNTER_FIELDS
    found = {name: int(i) for name, i in re.findall(r"#define\s+COUNTER_(\w+)\s+(\d+)", src)}
    assert found == {name.upper(): i for i, name in enumerate(names)}


def test_kernel_writes_counters_by_name():
    """render.cl writes each counter through its COUNTER_ index, never a bare position."""
    src = (clrt.kernel_dir() / "render.cl").read_text()
    names = layouts.COUNTER_FIELDS + layouts.GROUP_COUNTER_FIELDS
    assert not re.search(r"\bc\[\d+\]", src)
    for name in names:
        assert f"c[COUNTER_{name.upper()}]" in src, name


def test_render_kernel_parameters_match_host_names():
    """The host binds the render kernel's buffers by the names in layouts.RENDER_KERNEL_ARGS: they
    must be render.cl's parameters, in order."""
    src = (clrt.kernel_dir() / "render.cl").read_text()
    m = re.search(r"void\s+render\s*\(([^)]*)\)", src)
    assert m
    names = [re.findall(r"(\w+)\s*$", p.strip())[0] for p in m.group(1).split(",")]
    assert tuple(names) == layouts.RENDER_KERNEL_ARGS

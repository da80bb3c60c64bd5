"""Gather throughput of the OpenCL CPU device: cycles per AVX2 gather instruction of 8 dwords
(what a step of 8 lanes issues per corner-pair row today, once for the density and once for the
gradient) against one of 4 qwords (what a brick layout with a vertex's density and gradient in one
dword would issue twice per row). Where a gather costs about a cycle per element, as measured on
Zen 3, such a layout halves the gathers' time; where it costs per instruction, it gains nothing.

    python -m tilecast.bench.gathers [--rounds 5] [--iters 2000000] [--ghz GHZ] [--out DIR]

One work-item runs four independent gathers per loop iteration over an L1-resident 8 KiB buffer,
so the figure is throughput, not latency. The two kernels alternate round by round; medians of
--rounds. Cycles are wall seconds times the CPU clock (/proc/cpuinfo's "cpu MHz", or --ghz).
Needs an x86 CPU device built for AVX2 (PoCL's or Intel's). Writes gathers.json and gathers.md to
--out (default: print only)."""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from tilecast import clrt
from tilecast.atomic import atomic_write
from tilecast.bench.kernel_ab import cpu_ghz
from tilecast.bench.run import integer, number
from tilecast.variants import cpu_info

GATHERS_PER_ITERATION = 4
SOURCE = r"""
#if !defined(__AVX2__)
#error "needs AVX2 gathers"
#endif
#define GD(p, j) __builtin_ia32_gatherd_d256((int8)0, (const int*)(ulong)(p), (j), (int8)(-1), 1)
#define GQ(p, j) __builtin_ia32_gatherd_q256((long4)0, (const long*)(ulong)(p), (j), (long4)(-1), 1)

__kernel void dwords(__global const int* buf, __global int* out, int iters)
{
    int8 a0 = 0, a1 = 0, a2 = 0, a3 = 0;
    const int8 rows = (int8)(0, 36, 72, 108, 148, 180, 216, 252);
    for (int i = 0; i < iters; ++i) {
        const int8 j = (rows + i * 64) & 2047;
        a0 += GD(buf, j);
        a1 += GD(buf, j + 324);
        a2 += GD(buf, j + 648);
        a3 += GD(buf, j + 972);
    }
    const int8 s = a0 + a1 + a2 + a3;
    out[0] = s.s0 + s.s1 + s.s2 + s.s3 + s.s4 + s.s5 + s.s6 + s.s7;
}

__kernel void qwords(__global const int* buf, __global int* out, int iters)
{
    long4 a0 = 0, a1 = 0, a2 = 0, a3 = 0;
    const int4 rows = (int4)(0, 36, 72, 108);
    for (int i = 0; i < iters; ++i) {
        const int4 j = (rows + i * 64) & 2047;
        a0 += GQ(buf, j);
        a1 += GQ(buf, j + 324);
        a2 += GQ(buf, j + 648);
        a3 += GQ(buf, j + 972);
    }
    const long4 s = a0 + a1 + a2 + a3;
    out[0] = (int)(s.s0 + s.s1 + s.s2 + s.s3);
}
"""
KERNELS = {"dwords": 8, "qwords": 4}        # name -> elements per gather instruction


def measure(rounds=5, iters=2_000_000, ghz=None, device=None):
    rt = clrt.Runtime(device)
    if not rt.is_cpu:
        raise SystemExit(f"tilecast.bench.gathers: {rt.describe()['device']} is not a CPU device")
    import pyopencl as cl
    try:
        prg = cl.Program(rt.ctx, SOURCE).build(options=["-cl-std=CL1.2", "-w"])
    except cl.Error as e:
        raise SystemExit(f"tilecast.bench.gathers: the device cannot build AVX2 gathers:\n{e}") from None
    kernels = {name: cl.Kernel(prg, name) for name in KERNELS}
    buf = rt.to_device(np.arange(2048, dtype=np.int32))
    out = rt.empty(64)
    for k in kernels.values():                         # build the work-group functions, warm the caches
        k(rt.queue, (1,), (1,), buf, out, np.int32(1000))
    rt.finish()
    ghz = ghz or cpu_ghz()
    seconds = {name: [] for name in KERNELS}
    for r in range(rounds):
        for name in (KERNELS if r % 2 == 0 else reversed(list(KERNELS))):
            t = time.perf_counter()
            kernels[name](rt.queue, (1,), (1,), buf, out, np.int32(iters))
            rt.finish()
            seconds[name].append(time.perf_counter() - t)
    rows = []
    for name, elements in KERNELS.items():
        s = statistics.median(seconds[name])
        per_instr = s / (iters * GATHERS_PER_ITERATION)
        rows.append({"gather": name, "elements": elements, "seconds_median": s, "ns_per_instruction": per_instr * 1e9,
                     "cycles_per_instruction": per_instr * ghz * 1e9 if ghz else None,
                     "cycles_per_element": per_instr * ghz * 1e9 / elements if ghz else None})
    return {"device": rt.describe(), "cpu": cpu_info(), "ghz": ghz, "rounds": rounds, "iters": iters, "rows": rows}


def markdown(res):
    d, c = res["device"], res["cpu"]
    lines = [f"# Gather throughput: {d['device']} ({d['platform_version']})", "",
             f"CPU {c['model']} (AVX2 {c['avx2']}, AVX-512F {c['avx512f']}), {res['ghz'] or 0:.3f} GHz; one work-item, "
             f"{GATHERS_PER_ITERATION} independent gathers per iteration over an L1-resident buffer, "
             f"{res['iters']} iterations, medians of {res['rounds']} interleaved rounds.", "",
             "| gather | elements | ns / instruction | cycles / instruction | cycles / element |", "|---|---|---|---|---|"]
    for r in res["rows"]:
        cyc = "" if r["cycles_per_instruction"] is None else f"{r['cycles_per_instruction']:.2f}"
        cel = "" if r["cycles_per_element"] is None else f"{r['cycles_per_element']:.2f}"
        lines.append(f"| {r['gather']} | {r['elements']} | {r['ns_per_instruction']:.2f} | {cyc} | {cel} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=integer(1), default=5)
    p.add_argument("--iters", type=integer(1, np.iinfo(np.int32).max), default=2_000_000)
    p.add_argument("--ghz", type=number(0, above=True), default=None, help="CPU clock (default: /proc/cpuinfo)")
    p.add_argument("--device", default=None)
    p.add_argument("--out", default=None, help="folder for gathers.json and gathers.md")
    a = p.parse_args(argv)
    res = measure(a.rounds, a.iters, a.ghz, a.device)
    md = markdown(res)
    sys.stdout.write(md)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(out / "gathers.json", lambda f: f.write(json.dumps(res, indent=1).encode()))
        atomic_write(out / "gathers.md", lambda f: f.write(md.encode()))
        print(f"wrote {out / 'gathers.json'} and {out / 'gathers.md'}")


if __name__ == "__main__":
    main()

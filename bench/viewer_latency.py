"""Input to displayed frame in `tilecast view`, measured in the browser (issue 16): the page stamps
each request with performance.now() and its frame id, and records when the frame with that id has
been decoded and drawn. The server runs as `tilecast view VOL --port 0` in its own process, the
page in headless chromium (tilecast.viewer.headless).

    python -m tilecast.bench.viewer_latency [VOL.json] [--sizes 512,1024] [--repeats 15]
        [--out docs/bench] [--screenshot docs/viewer.png]

Per image size: `single`, one orbit step at a time, waiting for its frame (coarse preview, then
full frame); `drag`, orbit steps every 16 ms for 3 s as a mouse drag sends them (coarse; latest-wins
slots drop what a newer step supersedes), the latency of each frame shown and the frames shown per
second; `tf edit`, a gaussian widget moved along density one step at a time (each step a new TF:
classification, then the coarse or full frame). Overhead = latency - the server's render time of that frame (JPEG encoding, websocket,
decoding, drawing). Idle: the server process's CPU time (utime + stime from /proc) over 10 s with
the page open and nothing changing. Medians; writes viewer-latency.json and viewer-latency.md."""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from tilecast.atomic import atomic_write
from tilecast.variants import cpu_info
from tilecast.viewer.headless import chrome, displayed_frames, wait

from .run import MAX_SIZE, integer, integers, number


def start_server(volume):
    p = subprocess.Popen([sys.executable, "-m", "tilecast", "view", str(volume), "--port", "0", "-q"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = p.stdout.readline()
    if not line.startswith("tilecast view: http"):
        p.kill()
        raise RuntimeError(f"tilecast view did not start: {line!r}")
    return p, line.split(": ", 1)[1].strip()


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def shown(d, fid, timeout=120):
    return wait(lambda: next((f for f in displayed_frames(d) if f["id"] >= fid), None), timeout, f"frame {fid}")


def single(d, coarse, repeats):
    rows = []
    for i in range(repeats):
        fid = d.execute_script("return window.tilecast.orbit(0, 3, arguments[0])", coarse)
        f = shown(d, fid)
        if f["id"] == fid:
            rows.append(f)
    return rows


DRAG_JS = """const done = arguments[arguments.length - 1], t = window.tilecast, first = t.state.nextId;
const timer = setInterval(() => t.orbit(0, 1, true), 16);
setTimeout(() => { clearInterval(timer); done([first, t.state.nextId - 1]); }, arguments[0]);"""


TF_EDIT = {"density_range": [0, 255], "gradient_range": [0, 120],
           "widgets": [{"type": "gaussian", "center": [60, 40], "width": [12, 25], "opacity": 0.5,
                        "color": [1.0, 0.7, 0.4]}]}


def tf_edits(d, coarse, repeats, density_range):
    """A gaussian widget moved along density step by step, as dragging it does: each step a new TF
    (classification again) and its frame."""
    lo, hi = density_range
    rows = []
    for i in range(repeats):
        spec = json.loads(json.dumps(TF_EDIT))
        spec["density_range"] = [lo, hi]
        spec["widgets"][0]["center"][0] = lo + (0.2 + 0.02 * (i % 20)) * (hi - lo)
        spec["widgets"][0]["width"][0] = 0.05 * (hi - lo)
        fid = d.execute_script("return window.tilecast.editTf(arguments[0], arguments[1])", spec, coarse)
        f = shown(d, fid)
        if f["id"] == fid:
            rows.append(f)
    return rows


def drag(d, seconds):
    d.set_script_timeout(seconds + 30)
    first, last = d.execute_async_script(DRAG_JS, int(seconds * 1000))
    shown(d, last)
    frames = [f for f in displayed_frames(d) if first <= f["id"] <= last]
    return frames, last - first + 1


def summary(rows, requests=None, seconds=None):
    ms = [f["ms"] for f in rows]
    out = {"frames": len(rows), "latency_ms": statistics.median(ms), "latency_p90_ms": sorted(ms)[int(0.9 * (len(ms) - 1))],
           "render_ms": statistics.median(f["render_ms"] for f in rows),
           "encode_ms": statistics.median(f["encode_ms"] for f in rows),
           "overhead_ms": statistics.median(f["ms"] - f["render_ms"] for f in rows),
           "pixels": f"{rows[-1]['width']}x{rows[-1]['height']}"}
    if requests is not None:
        out.update(requests=requests, shown_per_second=len(rows) / seconds)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tilecast.bench.viewer_latency", description=__doc__.split("\n\n")[0])
    p.add_argument("volume", nargs="?", default=None, help="default: bonsai of ../shared/data")
    p.add_argument("--sizes", type=integers(1, MAX_SIZE), default=[512, 1024])
    p.add_argument("--repeats", type=integer(1), default=15)
    p.add_argument("--drag-seconds", type=number(0, above=True), default=3.0)
    p.add_argument("--idle-seconds", type=number(0, above=True), default=10.0)
    p.add_argument("--out", default=None)
    p.add_argument("--screenshot", default=None, help="also save a screenshot of the page (bonsai, 2-D TF)")
    args = p.parse_args(argv)
    if args.volume is None:
        from tilecast.bench.datasets import data_dir
        folder = data_dir()
        if folder is None:
            p.error("no VOL given and no ../shared/data/bonsai.json")
        args.volume = folder / "bonsai.json"
    load_before = os.getloadavg()
    server, url = start_server(args.volume)
    d = chrome(window=(1260, 880))
    results = []
    try:
        d.get(url)
        shown(d, 1)
        wait(lambda: d.execute_script("return window.tilecast.state.spec && window.tilecast.state.lastDrawn >= 2"),
             120, "the automatic TF's frame")
        for size in args.sizes:
            shown(d, d.execute_script("return window.tilecast.setSize(arguments[0])", size))
            single(d, True, 3)                                     # warm: coarse factor settles
            row = {"size": size}
            row["coarse"] = summary(single(d, True, args.repeats))
            row["full"] = summary(single(d, False, max(3, args.repeats // (2 if size > 512 else 1))))
            frames, requests = drag(d, args.drag_seconds)
            row["drag"] = summary(frames, requests, args.drag_seconds)
            results.append(row)
            print(json.dumps(row), flush=True)
        # TF edits last (they leave the page on their TF): classification + Phase I/II per step.
        size = args.sizes[0]
        shown(d, d.execute_script("return window.tilecast.setSize(arguments[0])", size))
        hist = d.execute_script("return window.tilecast.state.info.histogram.density_range")
        tf_edits(d, True, 2, hist)                                 # warm
        row = {"size": size, "tf edit coarse": summary(tf_edits(d, True, args.repeats, hist)),
               "tf edit full": summary(tf_edits(d, False, max(3, args.repeats // 2), hist))}
        results.append(row)
        print(json.dumps(row), flush=True)
        shown(d, d.execute_script("return window.tilecast.setSize(512)"))
        time.sleep(1.0)
        c0, t0 = cpu_seconds(server.pid), time.monotonic()
        time.sleep(args.idle_seconds)
        idle = (cpu_seconds(server.pid) - c0) / (time.monotonic() - t0)
        if args.screenshot:
            from selenium.webdriver.common.by import By
            from selenium.webdriver.support.ui import Select
            d.find_element(By.CSS_SELECTOR, "[data-role=view-3]").click()      # the paper's 45°/102°
            last = d.execute_script("return window.tilecast.state.lastDrawn")
            Select(d.find_element(By.CSS_SELECTOR, "[data-role=preset]")).select_by_value("triangles")
            wait(lambda: d.execute_script("return window.tilecast.state.lastDrawn") > last + 0, 120, "the preset")
            time.sleep(2.0)
            d.save_screenshot(str(args.screenshot))
    finally:
        d.quit()
        server.terminate()
        server.wait(30)
    cpu = cpu_info()
    isa = "AVX-512" if cpu.get("avx512f") else "AVX2" if cpu.get("avx2") else "no AVX2"
    name = Path(args.volume).stem
    md = [f"`tilecast view` latency, input event to displayed frame, measured in headless chromium "
          f"(performance.now() at the request, frame id, time the decoded JPEG is drawn); {name}, automatic TF, "
          f"view 45,102 far orbiting by 3° steps; server and browser on the same machine. CPU: {cpu.get('model')} "
          f"({isa}, {cpu.get('cpus')} CPUs). Medians ({args.repeats} single steps per case, fewer for 1024² full "
          f"frames; drag: steps every 16 ms for {args.drag_seconds:g} s).", "",
          f"`python -m tilecast.bench.viewer_latency {args.volume} --sizes {','.join(map(str, args.sizes))} "
          f"--repeats {args.repeats}`", "",
          f"Load average (1, 5, 15 min) before {', '.join(f'{v:.1f}' for v in load_before)}, after "
          f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}: other work on the machine slows the render times.", "",
          "| size | case | pixels rendered | latency ms | p90 ms | render ms | encode ms | overhead ms | shown / s |",
          "|---|---|---|---|---|---|---|---|---|"]
    for row in results:
        for case in (c for c in row if c != "size"):
            s = row[case]
            md.append(f"| {row['size']}² | {case} | {s['pixels']} | {s['latency_ms']:.0f} | {s['latency_p90_ms']:.0f} | "
                      f"{s['render_ms']:.0f} | {s['encode_ms']:.1f} | {s['overhead_ms']:.0f} | "
                      f"{s['shown_per_second']:.1f} of {s['requests'] / args.drag_seconds:.0f} asked |" if case == "drag"
                      else f"| {row['size']}² | {case} | {s['pixels']} | {s['latency_ms']:.0f} | "
                           f"{s['latency_p90_ms']:.0f} | {s['render_ms']:.0f} | {s['encode_ms']:.1f} | {s['overhead_ms']:.0f} | |")
    md += ["", f"Idle (page open, nothing changing, {args.idle_seconds:g} s): server process CPU {idle:.2%} of one core."]
    print("\n".join(md))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"cpu": cpu, "volume": str(args.volume), "repeats": args.repeats, "drag_seconds": args.drag_seconds,
               "rows": results, "idle_cpu_share": idle, "load_average_before": load_before,
               "load_average_after": os.getloadavg(), "created": time.strftime("%Y-%m-%d %H:%M:%S")}
        atomic_write(out / "viewer-latency.json", lambda f: f.write(json.dumps(doc, indent=1).encode()))
        atomic_write(out / "viewer-latency.md", lambda f: f.write(("\n".join(md) + "\n").encode()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

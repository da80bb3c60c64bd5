"""`tilecast bench` end to end on a tiny generated volume: the JSON holds every run and peer it was
asked for, what it ran on (device, CPU, variant), the report every table, and Table I tells a
cached index from a fresh build; `--compare` puts two runs side by side or refuses; kernel_ab and
the gather bench."""
import json

import shutil

import pytest

from tilecast.bench import run


def _bench(out, *extra):
    argv = ["--datasets", "", "--generated", "24", "--sizes", "32", "--distances", "far", "--k", "4",
            "--repeats", "1", "--out", str(out), *extra]
    assert run.main(argv) == 0
    return json.loads((out / "bench.json").read_text()), (out / "bench.md").read_text()


def test_bench_writes_the_tables_and_peers(tmp_path, monkeypatch):
    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    # --lanes 8: the peer (1 lane) must differ from the main run whatever the probe would choose
    results, report = _bench(tmp_path / "a", "--sweep", "0,2", "--tile-peer", "8", "--lanes-peer", "--lanes", "8")
    (entry,) = results["datasets"]
    assert entry["lanes"] == 8 and results["env"]["variant"]["lanes"] == 8
    assert results["env"]["variant"]["chosen_by"] == "--lanes"
    assert sorted(r["k"] for r in entry["runs"]) == [0, 4]
    for run_ in entry["runs"] + entry["sweep"] + entry["tile_peer"] + entry["lanes_peer"]:
        assert len(run_["views"]) == 6                      # the paper's six viewpoints
        assert all(v["frame_seconds"]["median"] > 0 for v in run_["views"])
    assert [s["k"] for s in entry["sweep"]] == [0, 2]
    assert entry["tile_peer"][0]["tile_size"] == 8 and entry["lanes_peer"][0]["lanes"] == 1
    # the peers render the same frames: equal compositions, view by view
    main = next(r for r in entry["runs"] if r["k"] == 4)["views"]
    for peer in (entry["tile_peer"][0]["views"], entry["lanes_peer"][0]["views"]):
        assert [v["counters"]["compositions"] for v in peer] == [v["counters"]["compositions"] for v in main]
    for title in ("## Table I:", "## Table II:", "## Table III:", "## Table IV:", "## Table VI:", "## k sweep:",
                  "another vector lanes", "another list tile side"):
        assert title in report, title
    assert not entry["index_from_cache"] and "(cache)" not in report

    again, report2 = _bench(tmp_path / "b")
    assert again["datasets"][0]["index_from_cache"]
    assert "(cache)" in report2.split("## Table II:")[0]


def test_kernel_ab_tells_equal_kernels_from_changed_ones(tmp_path, monkeypatch):
    """bench.kernel_ab: the installed kernels against a copy of themselves (equal images and counters)
    and against a copy whose early termination was changed (both must be reported as different)."""
    import shutil

    import tilecast as tc
    from conftest import device_spec
    from tilecast.bench import datasets, kernel_ab
    from tilecast.clrt import kernel_dir

    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    same, changed = tmp_path / "same", tmp_path / "changed"
    shutil.copytree(kernel_dir(), same)
    shutil.copytree(kernel_dir(), changed)
    edited = 0                                  # early termination at half the opacity (accumulate.h)
    opaque_at = "(tr) <= 1.0f - (ert)"
    for src in sorted(changed.glob("*.[ch]*")):
        text = src.read_text()
        edited += text.count(opaque_at)
        src.write_text(text.replace(opaque_at, "(tr) <= 1.0f - 0.5f * (ert)"))
    assert edited >= 1, f"no {opaque_at!r} in the kernels: update this test's edit"
    vol = datasets.generated(24)
    cams = [tc.Camera.paper_view(vol, zenith=45, azimuth=a, distance="close", width=24, height=24) for a in (12, 102)]
    res = kernel_ab.compare([kernel_dir(), same, changed], vol, cams, rounds=2, k=4, device=device_spec())
    base, copy, other = res["versions"]
    assert base["ratio_median"] == 1.0 and base["counters_equal"] and base["max_abs_image_difference"] == 0.0
    assert copy["counters_equal"] and copy["max_abs_image_difference"] == 0.0 and copy["ratio_median"] > 0
    assert not other["counters_equal"] and other["max_abs_image_difference"] > 0


def test_ablations_apply_to_the_kernels_and_change_what_they_say(tmp_path, monkeypatch):
    """bench.ablate: every ablation's edit applies to the installed kernels; the ablated kernels build
    and each renders a different image (the gathers only where the device's kernels use them: an x86
    CPU with AVX2); a kernels folder that lacks an edit's text is refused by name."""
    import shutil

    import tilecast as tc
    from conftest import device_spec
    from tilecast.bench import ablate, datasets, kernel_ab
    from tilecast.clrt import kernel_dir

    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    folders = ablate.make_ablations(kernel_dir(), tmp_path / "abl")
    assert set(folders) == set(ablate.ABLATIONS)
    for name, folder in folders.items():
        file = ablate.ABLATIONS[name][0]
        assert (folder / file).read_text() != (kernel_dir() / file).read_text(), name
    vol = datasets.generated(24)
    cams = [tc.Camera.paper_view(vol, zenith=45, azimuth=12, distance="close", width=24, height=24)]
    res = kernel_ab.compare([kernel_dir(), *folders.values()], vol, cams, rounds=1, k=4, device=device_spec(),
                            lanes=8)
    from tilecast.clrt import default_runtime
    from tilecast.variants import cpu_info
    gathers = default_runtime(device_spec()).is_cpu and cpu_info()["avx2"]
    for name, v in zip(folders, res["versions"][1:]):
        if name != "no-gathers" or gathers:
            assert v["max_abs_image_difference"] > 0, name
    broken = tmp_path / "broken"
    shutil.copytree(kernel_dir(), broken)
    (broken / "simd.h").write_text((broken / "simd.h").read_text().replace("gatherd_d256", "gather_other"))
    with pytest.raises(ablate.AblationError, match="no-gathers.*simd.h"):
        ablate.make_ablations(broken, tmp_path / "abl2")


@pytest.mark.skipif(shutil.which("callgrind_control") is None, reason="valgrind is not installed")
def test_instruction_counts_tell_a_lighter_kernel_from_the_kernels(tmp_path, monkeypatch):
    """bench.instructions: the walk-only ablation executes fewer instructions per step than the kernels
    for the same frame (it takes a few more steps: it never terminates early); a folder whose kernel
    does not build is an InstructionsError."""
    from tilecast.bench import ablate, instructions
    from tilecast.bench.datasets import data_dir
    from tilecast.clrt import default_runtime, kernel_dir

    folder = data_dir()
    if folder is None:
        pytest.skip("no ../shared/data")
    if "Portable Computing Language" not in default_runtime().device.platform.name:
        pytest.skip("callgrind counts PoCL's work-group function")
    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    walk_only = ablate.make_ablations(kernel_dir(), tmp_path / "abl", ("walk-only",))["walk-only"]
    cfg = {"dataset": "bonsai", "data": str(folder), "size": 12, "distance": "far", "view": [45.0, 12.0],
           "k": 70, "lanes": 8}
    full, light = instructions.count(kernel_dir(), cfg), instructions.count(walk_only, cfg)
    assert 0 < full["steps"] <= light["steps"]
    assert 0 < light["instructions_per_step"] < full["instructions_per_step"]
    broken = tmp_path / "broken"
    shutil.copytree(kernel_dir(), broken)
    (broken / "walk.h").write_text((broken / "walk.h").read_text() + "\n#error not a kernel\n")
    with pytest.raises(instructions.InstructionsError, match="worker"):
        instructions.count(broken, cfg)


def test_bench_records_device_cpu_and_variant_and_compares_runs(tmp_path, monkeypatch, capsys):
    """The JSON carries device, driver, CPU model and ISA flags and the variant with the probe's
    record; `--compare A B` prints both side by side, and refuses files that are not bench JSON or
    whose cases differ (exit 2, a message naming the file or the cases)."""
    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("TILECAST_PROBE", "0")          # the fixed default: no timing in this test
    a, report = _bench(tmp_path / "a")
    env = a["env"]
    assert {"device", "platform_version", "driver", "compute_units"} <= set(env["device"])
    assert {"model", "avx2", "avx512f"} <= set(env["cpu"])
    assert env["variant"]["lanes"] == a["datasets"][0]["lanes"] and env["variant"]["chosen_by"] == "fixed"
    assert "Variant: lanes" in report and "No probe: TILECAST_PROBE=0" in report
    _bench(tmp_path / "b", "--lanes", "1")
    capsys.readouterr()
    a_json, b_json = tmp_path / "a" / "bench.json", tmp_path / "b" / "bench.json"
    assert run.main(["--compare", str(a_json), str(b_json)]) == 0
    out = capsys.readouterr().out
    assert "| variant | lanes 8 (fixed) | lanes 1 (--lanes) |" in out
    rows = [line for line in out.splitlines() if line.startswith("| shells24 |")]
    assert len(rows) == 2 and all(row.endswith("| yes |") for row in rows)     # k = 0 and k = 4, same work

    _bench(tmp_path / "c", "--k", "3")
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text(json.dumps({"hello": 1}))
    for other, message in ((tmp_path / "c" / "bench.json", "do not measure the same cases"),
                           (tmp_path / "bad.json", "not JSON"), (tmp_path / "other.json", "not a tilecast bench JSON"),
                           (tmp_path / "missing.json", "cannot read it")):
        capsys.readouterr()
        assert run.main(["--compare", str(a_json), str(other)]) == 2
        err = capsys.readouterr().err
        assert message in err and "tilecast bench: error:" in err, err


def test_portability_verdicts_and_table():
    """bench.portability's summary on a canned result: the probe's choice against the best variant
    per runtime, and the table's ratios."""
    from tilecast.bench import portability

    def row(rt, lanes, s, best, chosen):
        return {"runtime": rt, "lanes": lanes, "phase2_seconds_per_view": s, "ratio_to_best": s / best,
                "probe_choice": chosen}
    desc = {"platform_version": "OpenCL 3.0 X", "driver": "1"}
    result = {"runtimes": {"pocl": desc, "intel": desc}, "cpu": {"model": "M", "avx2": True},
              "started": "now", "kernels": "k", "kernel_hash": "h", "views": 6, "k": 70, "rounds": 5,
              "rows": [row("pocl", 1, 1.0, 0.5, False), row("pocl", 8, 0.5, 0.5, True),
                       row("intel", 1, 1.0, 1.0, False), row("intel", 8, 3.0, 1.0, True)],
              "probes": {"pocl": {"lanes": 8, "table": [], "rounds": 3, "seconds": 1.0},
                         "intel": {"lanes": 8, "table": [], "rounds": 3, "seconds": 1.0}},
              "bit_identical_to_first": {"pocl lanes 1": True}}
    v = portability.verdicts(result)
    assert v["pocl"] == {"probe_lanes": 8, "best_lanes": 8, "ratio": 1.0, "within_target": True}
    assert v["intel"]["best_lanes"] == 1 and v["intel"]["ratio"] == 3.0 and not v["intel"]["within_target"]
    md = portability.markdown(result, "cmd")
    assert "| intel | OpenCL 3.0 X | 1 | 8 | 3.0000 | 3.00× | 6.00× | chosen |" in md
    assert "NOT within 1.25×" in md and "Command: `cmd`" in md


def test_bench_with_a_missing_device_exits_2(capsys):
    from tilecast.bench.run import main
    assert main(["--quick", "--device", "no such device anywhere"]) == 2
    err = capsys.readouterr().err
    assert "tilecast bench: error:" in err and "no such device anywhere" in err


def test_warm_start_cli_times_warm_renders_of_a_cached_volume(tmp_path):
    """bench.warm_start --cli: every timed run took its index from the cache filled by the first, the
    frame is a part of the wall time, and the peak RSS is in bytes (an interpreter with OpenCL is
    tens of MB, far more than ru_maxrss's kilobytes read as bytes)."""
    import numpy as np
    from tilecast.bench import warm_start
    vol = tmp_path / "v.npy"
    z, y, x = np.mgrid[:24, :24, :24]
    np.save(vol, (((x - 12) ** 2 + (y - 12) ** 2 + (z - 12) ** 2) < 80).astype(np.uint8) * 200)
    warm_start.main(["--cli", str(vol), "--size", "32", "--repeats", "2", "--cache-dir", str(tmp_path / "c"),
                     "--name", "t", "--out", str(tmp_path / "out")])
    result = json.loads((tmp_path / "out" / "warm-start-cli-t.json").read_text())
    (entry,) = result["volumes"]
    assert len(entry["runs"]) == 2 and entry["data_bytes"] == 24 ** 3
    for r in entry["runs"]:
        assert 0 < r["frame"] < r["wall"] and abs(r["beyond_frame"] - (r["wall"] - r["frame"])) < 1e-9
        assert r["peak_rss"] > 20 * 2**20
    assert "| v.npy | 0 |" in (tmp_path / "out" / "warm-start-cli-t.md").read_text()


def test_gather_bench_measures_both_gathers(tmp_path):
    """bench.gathers: both kernels build and run on the CPU device, and the report carries a
    positive time per instruction for 8-dword and 4-qword gathers (skipped without AVX2 gathers)."""
    from conftest import device_spec
    from tilecast.bench import gathers
    from tilecast.variants import cpu_info

    if not cpu_info()["avx2"]:
        pytest.skip("the gather bench needs an AVX2 CPU")
    res = gathers.measure(rounds=1, iters=2000, ghz=2.0, device=device_spec())
    assert [(r["gather"], r["elements"]) for r in res["rows"]] == [("dwords", 8), ("qwords", 4)]
    for r in res["rows"]:
        assert r["ns_per_instruction"] > 0 and r["cycles_per_element"] == r["cycles_per_instruction"] / r["elements"]
    assert "| dwords | 8 |" in gathers.markdown(res)


def test_measure_view_refuses_zero_repeats():
    from tilecast.bench.protocol import measure_view
    from tilecast.errors import RenderOptionError
    with pytest.raises(RenderOptionError, match="repeats"):
        measure_view(None, None, None, (45, 12), "far", 16, repeats=0)


def _no_probe(monkeypatch):
    """Make the device probe fail the test: option errors must come before it."""
    import tilecast as tc

    def probe(*_, **__):
        raise AssertionError("the device was probed before the options were checked")
    monkeypatch.setattr(tc.clrt, "default_runtime", probe)


@pytest.mark.parametrize("argv, option", [
    (["--quick", "--scaling", "0"], "--scaling"),
    (["--generated", "16", "--sizes", "16", "--repeats", "0"], "--repeats"),
    (["--sizes", "0"], "--sizes"),
    (["--sizes", "99999999"], "--sizes"),
    (["--sizes", ","], "--sizes"),
    (["--k", "-1"], "--k"),
    (["--k", "nan"], "--k"),
    (["--sweep", "0,-3"], "--sweep"),
    (["--generated", "1"], "--generated"),
    (["--generated", "100000"], "--generated"),
    (["--scaling", "1,5000"], "--scaling"),
    (["--scaling-rounds", "0"], "--scaling-rounds"),
    (["--distances", "nan"], "--distances"),
    (["--distances", "0"], "--distances"),
    (["--quick", "--sizes", "1024"], "--sizes"),
    (["--quick", "--repeats", "5"], "--repeats"),
    (["--quick", "--datasets", "engine"], "--datasets"),
])
def test_bench_refuses_bad_options_before_the_probe(tmp_path, monkeypatch, capsys, argv, option):
    """Fuzzed options: exit 2 with argparse's one-line error naming the option and the value, before
    the device probe, and no --out folder left behind. --quick is a fixed case, so it refuses the
    options it fixes rather than ignoring them."""
    _no_probe(monkeypatch)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        run.main([*argv, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("tilecast bench: error:") and option in err, err
    if "--quick" not in argv:
        assert argv[-1].split(",")[-1] in err, err          # the value given
    assert not out.exists()


def test_bench_refuses_a_missing_dataset_and_an_out_file_before_the_probe(tmp_path, monkeypatch, capsys):
    _no_probe(monkeypatch)
    (tmp_path / "bonsai.json").write_text("{}")             # data_dir() takes a folder holding bonsai.json
    out = tmp_path / "out"
    assert run.main(["--data", str(tmp_path), "--datasets", "bonsai,nosuch", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nosuch.json" in err and "--datasets" in err and not out.exists(), err
    with pytest.raises(SystemExit) as exc:
        run.main(["--out", str(tmp_path / "bonsai.json")])
    assert exc.value.code == 2 and "--out" in capsys.readouterr().err


@pytest.mark.parametrize("argv, option", [(["--threads", "0"], "--threads"), (["--threads", "1,-2"], "--threads"),
                                          (["--rounds", "0"], "--rounds"), (["--warmup", "-1"], "--warmup")])
def test_scaling_refuses_bad_counts_before_starting_a_worker(capsys, argv, option):
    from tilecast.bench import scaling
    with pytest.raises(SystemExit) as exc:
        scaling.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and option in err and argv[-1].split(",")[-1] in err, err


@pytest.mark.parametrize("argv, message", [
    (["--datasets", ""], "nothing to measure"),
    (["--data", "{tmp}/nofolder", "--datasets", "bonsai"], "--data"),
    (["--data", "{tmp}", "--datasets", "bonsai"], "bonsai.json"),           # not ../shared/data instead
    (["--datasets", "", "--generated", "16", "--scaling", "1", "--scaling-dataset", "nosuch"], "--scaling-dataset"),
])
def test_bench_refuses_missing_inputs_before_the_probe(tmp_path, monkeypatch, capsys, argv, message):
    """No volume to measure, a --data that is not a folder or lacks the dataset (it is never passed
    over for ../shared/data), a Table V dataset that is not there: exit 2 before the probe, no --out."""
    _no_probe(monkeypatch)
    out = tmp_path / "out"
    assert run.main([a.format(tmp=tmp_path) for a in argv] + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "tilecast bench: error:" in err and message in err and not out.exists(), err


TOOL_BAD_OPTIONS = [
    ("modes", ["--views", "0"], "--views"), ("modes", ["--repeats", "0"], "--repeats"),
    ("modes", ["--size", "nan"], "--size"),
    ("portability", ["--views", "7"], "--views"), ("portability", ["--rounds", "0"], "--rounds"),
    ("portability", ["--lanes", "1,3"], "--lanes"),
    ("kernel_ab", ["A", "B", "--rounds", "0"], "--rounds"), ("kernel_ab", ["A", "B", "--threads", "-1"], "--threads"),
    ("kernel_ab", ["A", "B", "--ghz", "nan"], "--ghz"),
    ("vtk_peer", ["--size", "512,0"], "--size"), ("vtk_peer", ["--views", "nan,1"], "--views"),
    ("vtk_peer", ["--repeats", "0"], "--repeats"),
    ("dense", ["--threads", "0"], "--threads"), ("dense", ["--alpha", "0"], "--alpha"),
    ("dense", ["--n", "1"], "--n"), ("dense", ["--render-size", "99999"], "--render-size"),
    ("clip", ["VOL", "--rounds", "0"], "--rounds"), ("clip", ["VOL", "--view", "45"], "--view"),
    ("clip", ["VOL", "--size", "-5"], "--size"),
    ("gathers", ["--iters", "0"], "--iters"), ("gathers", ["--ghz", "-1"], "--ghz"),
    ("gathers", ["--rounds", "nan"], "--rounds"),
    ("large", ["VOL", "--repeats", "0"], "--repeats"), ("large", ["VOL", "--k", "-1"], "--k"),
    ("warm_start", ["--shape", "512,512"], "--shape"), ("warm_start", ["--repeats", "0"], "--repeats"),
    ("viewer_latency", ["--sizes", "0"], "--sizes"), ("viewer_latency", ["--drag-seconds", "inf"], "--drag-seconds"),
    ("mpi", ["--ranks", "0"], "--ranks"), ("mpi", ["--rounds", "0"], "--rounds"), ("mpi", ["--lanes", "3"], "--lanes"),
    ("out_of_core", ["--budget-mib", "nan"], "--budget-mib"), ("out_of_core", ["--shape", "0,1,1"], "--shape"),
    ("out_of_core", ["--repeats", "0"], "--repeats"),
    ("rmi", ["--out", "OUT", "--shape", "1,2,2"], "--shape"), ("rmi", ["--out", "OUT", "--seed", "-1"], "--seed"),
    ("classify", ["VOL", "--repeats", "0"], "--repeats"),
    ("gallery", ["--out", "OUT", "--size", "4"], "--size"), ("gallery", ["--out", "OUT", "--view", "a,b"], "--view"),
    ("ablate", ["--rounds", "0"], "--rounds"), ("ablate", ["--lanes", "3"], "--lanes"),
    ("ablate", ["--json", "/nonexistent-folder/a.json"], "--json"),
    ("clip", ["VOL", "--distance", "near"], "--distance"), ("modes", ["--distance", "-1"], "--distance"),
    ("vtk_peer", ["--distance", "inf"], "--distance"),
    ("instructions", ["K", "--size", "0"], "--size"), ("instructions", ["K", "--view", "nan,1"], "--view"),
    ("kernel_ab", ["A", "B", "--json", "/nonexistent-folder/a.json"], "--json"),
]


@pytest.mark.parametrize("tool, argv, option", TOOL_BAD_OPTIONS)
def test_bench_tools_refuse_bad_numbers_while_parsing(tool, argv, option, monkeypatch, capsys):
    """Each standalone bench tool turns a zero, negative, NaN or absurd count into argparse's error
    naming the option (exit 2), before it loads a volume, starts a device or a process."""
    import importlib
    import subprocess
    import tilecast
    from tilecast import clrt, render
    from tilecast.bench import datasets

    def fail(*a, **kw):
        pytest.fail(f"{tool} {argv} got past parsing")
    for owner, name in [(tilecast, "Renderer"), (render, "Renderer"), (tilecast, "load"), (clrt, "default_runtime"),
                        (subprocess, "Popen"), (datasets, "load_dataset"), (datasets, "data_dir")]:
        monkeypatch.setattr(owner, name, fail)
    module = importlib.import_module(f"tilecast.bench.{tool}")
    with pytest.raises(SystemExit) as exc:
        module.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {option}" in err and argv[-1] in err, err

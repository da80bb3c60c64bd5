"""`tilecast bench` end to end on a tiny generated volume: the JSON holds every run and peer it was
asked for, the report every table, and Table I tells a cached index from a fresh build."""
import json

from tilecast.bench import run


def _bench(out, *extra):
    argv = ["--datasets", "", "--generated", "24", "--sizes", "32", "--distances", "far", "--k", "4",
            "--repeats", "1", "--out", str(out), *extra]
    assert run.main(argv) == 0
    return json.loads((out / "bench.json").read_text()), (out / "bench.md").read_text()


def test_bench_writes_the_tables_and_peers(tmp_path, monkeypatch):
    monkeypatch.setenv("TILECAST_CACHE_DIR", str(tmp_path / "cache"))
    results, report = _bench(tmp_path / "a", "--sweep", "0,2", "--tile-peer", "8", "--lanes-peer")
    (entry,) = results["datasets"]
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
    src = (changed / "sampling.h").read_text()
    assert src.count("ca >= ert") >= 3
    (changed / "sampling.h").write_text(src.replace("ca >= ert", "ca >= 0.5f * ert"))
    vol = datasets.generated(24)
    cams = [tc.Camera.paper_view(vol, zenith=45, azimuth=a, distance="close", width=24, height=24) for a in (12, 102)]
    res = kernel_ab.compare([kernel_dir(), same, changed], vol, cams, rounds=2, k=4, device=device_spec())
    base, copy, other = res["versions"]
    assert base["ratio_median"] == 1.0 and base["counters_equal"] and base["max_abs_image_difference"] == 0.0
    assert copy["counters_equal"] and copy["max_abs_image_difference"] == 0.0 and copy["ratio_median"] > 0
    assert not other["counters_equal"] and other["max_abs_image_difference"] > 0

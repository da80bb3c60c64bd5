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

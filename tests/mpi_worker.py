"""Run under mpiexec by tests/test_mpi.py: render a scenes.py case with tilecast.distributed.

    python tests/mpi_worker.py VOLUME_FILE VOLUME_NAME TF_NAME VIEWS SIZE ERT OUT_PREFIX [k=V ...]

VOLUME_NAME / TF_NAME name scenes.py's volume (for its ranges) and TF ("-": the volume file and the
distributed automatic TF); VIEWS, separated by "|", are scenes.py's camera names or
"eye=X,Y,Z;target=X,Y,Z[;up=X,Y,Z][;fov=F]". Rank 0 saves OUT_PREFIX-<i>.npy per view."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import scenes  # noqa: E402
import tilecast as tc  # noqa: E402
from tilecast import distributed  # noqa: E402


def camera(vol, view, size):
    if view.startswith("eye="):
        f = dict(part.split("=") for part in view.split(";"))
        vec = lambda s: [float(v) for v in s.split(",")]
        return tc.Camera(vec(f["eye"]), vec(f["target"]), vec(f.get("up", "0,0,1")), float(f.get("fov", 30)),
                         size, size)
    return scenes.camera(vol, view, size, size)


def main(argv):
    path, vol_name, tf_name, views, size, ert, out = argv[:7]
    options = {k: int(v) for k, v in (a.split("=") for a in argv[7:])}
    vol = scenes.volume(vol_name) if vol_name != "-" else None
    dr = distributed.DistributedRenderer(path, ert=float(ert), step=0.5, lanes=8, **options)
    tf = scenes.transfer_function(vol, tf_name) if tf_name != "-" else dr.default_transfer_function()
    if tf_name == "-":
        h = dr.global_histogram()
        if dr.rank == 0:
            np.savez(f"{out}-hist.npz", histogram=h.histogram, density_edges=h.histogram_edges[0],
                     gradient_edges=h.histogram_edges[1], table=tf.table)
    for i, view in enumerate(views.split("|")):
        frame = dr.render(tf, camera(vol if vol is not None else dr, view, int(size)))
        if frame is not None:
            np.save(f"{out}-{i}.npy", frame.rgba)

if __name__ == "__main__":
    main(sys.argv[1:])

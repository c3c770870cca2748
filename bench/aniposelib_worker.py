"""aniposelib's own sequence optimiser on points that bench_aniposelib.py saved: run by that
bench in a virtual environment of its own that has aniposelib (its opencv-contrib-python,
numba and jax do not belong in handgraph's), never imported by handgraph.

    python bench/aniposelib_worker.py RIG.toml POINTS.npz OUT.npz

POINTS.npz: ``names`` [C] the cameras in the points' order, ``points`` [C, N, J, 2] (NaN
missing), ``constraints`` [K, 2] (CameraGroup.triangulate_optim's limbs; its other settings are
its defaults), ``calls`` (how many times to run it: the first also compiles aniposelib's numba
functions) and ``task``: "optim" (the sequence
optimiser) or "ransac" (its RANSAC triangulation alone, of the first ``ransac_points`` points).
OUT.npz: ``points3d`` [N, J, 3] of the last call (optim) and ``seconds`` [calls], each call's
wall time.
"""

import sys
import time
import warnings

import numpy as np
from aniposelib.cameras import CameraGroup
from numba.core.errors import NumbaWarning

# aniposelib's numba functions fall back to object mode, with a page of warnings each.
warnings.simplefilter("ignore", NumbaWarning)


def main() -> None:
    rig_path, points_path, out_path = sys.argv[1:4]
    data = np.load(points_path)
    # CameraGroup.load orders the TOML's tables by key, so cam_10 comes before cam_2: put the
    # cameras back in the points' order by name.
    by_name = {camera.get_name(): camera for camera in CameraGroup.load(rig_path).cameras}
    cameras = CameraGroup([by_name[str(name)] for name in data["names"]])
    points = data["points"]
    seconds, points3d = [], np.empty((0, 3))
    for _ in range(int(data["calls"])):
        started = time.perf_counter()
        if str(data["task"]) == "ransac":
            cameras.triangulate_ransac(points.reshape(points.shape[0], -1, 2)[:, : int(data["ransac_points"])])
        else:
            points3d = cameras.triangulate_optim(points, constraints=data["constraints"].tolist())
        seconds.append(time.perf_counter() - started)
    np.savez(out_path, points3d=points3d, seconds=np.array(seconds))


if __name__ == "__main__":
    main()

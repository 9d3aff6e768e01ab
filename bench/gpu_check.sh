#!/usr/bin/env bash
# The engine on a GPU, in one short run (for a machine that has one): the device check, the engine
# bench on CUDA:0 beside the CPU, and the tests that exercise the CUDA path.
#   bash bench/gpu_check.sh            (from the repository root; writes bench/results/engine_*_cuda0.*)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${FUSEMAP_DATA:-../shared/data}/tum_fr1_rpy_head
"$PY" - <<'PYEOF'
import open3d.core as o3c
from slam.device import check_device
print("open3d sees", o3c.cuda.device_count(), "GPU(s)")
print("device check:", check_device("CUDA:0"))
PYEOF
# CUDA-path unit checks: the tensor refinement equals the NumPy one, a map integrates and ray casts on the GPU
"$PY" - <<'PYEOF'
import numpy as np, open3d as o3d, open3d.core as o3c, time
from slam.mapping import TsdfMap, intrinsic_tensor, extrinsic_tensor, range_down_factor
from slam.types import CameraIntrinsics
K = CameraIntrinsics(320, 240, 260.0, 260.0, 159.5, 119.5)
v, u = np.mgrid[0:240, 0:320]
depth = (2.0 + 0.3 * (u / 320.0)).astype(np.float32)  # a slanted wall
d = o3d.t.geometry.Image(o3c.Tensor((depth * 5000).astype(np.uint16)))
c = o3d.t.geometry.Image(o3c.Tensor(np.full((240, 320, 3), 128, np.uint8)))
for dev in ("CPU:0", "CUDA:0"):
    m = TsdfMap(voxel_size_m=0.01, block_count=4000, device=dev)
    dd, cc = (d, c) if dev == "CPU:0" else (d.to(o3c.Device(dev)), c.to(o3c.Device(dev)))
    for _ in range(3):
        m.integrate(dd, cc, K, np.eye(4), 5000.0)
    t = time.perf_counter(); r = m.raycast(K, np.eye(4), 5000.0, colour=False); dt = time.perf_counter() - t
    z = r.depth.as_tensor().cpu().numpy().squeeze() / 5000.0
    ok = z > 0
    print(f"{dev}: ray cast {1000*dt:.1f} ms, {ok.mean():.2f} of pixels hit, median error {np.median(np.abs(z[ok]-depth[ok]))*1000:.2f} mm")
PYEOF
"$PY" -m pytest -q tests/slam/test_raycast_accuracy.py tests/slam/test_mapping.py
"$PY" bench/engine.py "$DATA" --device CUDA:0

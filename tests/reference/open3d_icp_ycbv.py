#!/usr/bin/env python3
"""Open3D's point-to-plane ICP (the refiner the paper used) from the same starts as dpod's
`--refine icp` on the real YCB-Video clip, for the comparison of issue 17 (item 3).

Usage (from the repository root; `pip install open3d pillow numpy`):

    DPOD_ICP_STARTS=/tmp/icp_starts.json DPOD_DATA=../shared/data \
        cargo test -p dpod-tests --test integration icp_ycbv_real:: -- --nocapture
    python3 tests/reference/open3d_icp_ycbv.py /tmp/icp_starts.json

The test writes, per setting (5° / 15 mm and 10° / 30 mm off the ground truth), every
instance's start, ground truth and dpod result with the models' ICP points. This script gives
Open3D the same inputs dpod's ICP gets (`crates/dpod/src/icp_refine.rs`):

- scene points: the sensor depth inside the visible box, within 0.6 diameters of the start's
  centre depth, back-projected with the image's intrinsics; their normals estimated by Open3D
  (hybrid search: 10 mm, 30 neighbours), oriented towards the camera;
- model points: the same 3000 area-sampled points, those facing the camera at the start;
- maximum correspondence distance 0.1 diameters clamped to [5, 30] mm, at most 30 iterations,
  relative fitness / RMSE 1e-6 (dpod's `IcpOptions` defaults);

and prints, for both refiners, the fractions with ADD-S below 0.1 d and 0.05 d and the mean
ADD-S (the 3000 points, in diameters), with the time per object (Open3D: selecting the scene
points, their normals and ICP; dpod: the test's `refine_with_depth`, which does the same work).
"""
import json
import sys
import time

import numpy as np
import open3d as o3d
from PIL import Image


def pose(p):
    return np.array(p["R"], dtype=np.float64).reshape(3, 3), np.array(p["t"], dtype=np.float64)


def adds(points, est, truth):
    """Mean distance from each point at `truth` to the closest point at `est` (ADD-S as
    `dpod_geometry::adds` computes it)."""
    (re, te), (rt, tt) = est, truth
    a = points @ rt.T + tt
    b = points @ re.T + te
    best = np.empty(len(a))
    for i in range(0, len(a), 500):
        d = ((a[i : i + 500, None, :] - b[None, :, :]) ** 2).sum(-1)
        best[i : i + 500] = np.sqrt(d.min(1))
    return best.mean()


def scene_points(depth, inst, model, start):
    h, w = depth.shape
    fx, fy, cx, cy = inst["camera"]
    bx, by, bw, bh = inst["bbox_visib"]
    x0, y0 = max(int(np.floor(bx)), 0), max(int(np.floor(by)), 0)
    x1, y1 = min(int(np.ceil(bx + bw)), w), min(int(np.ceil(by + bh)), h)
    r, t = start
    z = (r @ np.array(model["centre"]) + t)[2]
    d = depth[y0:y1, x0:x1]
    ys, xs = np.nonzero((d > 0) & (np.abs(d - z) < 0.6 * model["diameter"]))
    zz = d[ys, xs]
    px, py = xs + x0, ys + y0
    return np.stack([(px - cx) * zz / fx, (py - cy) * zz / fy, zz], axis=1)


def main(path):
    settings = json.load(open(path))
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    for s in settings:
        models = {
            k: {
                "points": np.array(m["points"]),
                "normals": np.array(m["normals"]),
                "centre": m["centre"],
                "diameter": m["diameter"],
            }
            for k, m in s["models"].items()
        }
        rows, o3d_s, dpod_s = [], 0.0, 0.0
        for inst in s["instances"]:
            m = models[str(inst["obj_id"])]
            start, truth, dpod = pose(inst["start"]), pose(inst["truth"]), pose(inst["dpod"])
            r, t = start
            pc = m["points"] @ r.T + t
            nc = m["normals"] @ r.T
            source_pts = m["points"][(nc * pc).sum(1) < 0]
            depth = np.asarray(Image.open(inst["depth"]), dtype=np.float64) * inst["depth_scale"]
            began = time.perf_counter()
            pts = scene_points(depth, inst, m, start)
            refined = start
            if len(pts) >= 50 and len(source_pts) >= 3:
                target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
                target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=10.0, max_nn=30))
                target.orient_normals_towards_camera_location(np.zeros(3))
                source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source_pts))
                init = np.eye(4)
                init[:3, :3], init[:3, 3] = r, t
                dist = min(max(0.1 * m["diameter"], 5.0), 30.0)
                res = o3d.pipelines.registration.registration_icp(
                    source,
                    target,
                    dist,
                    init,
                    o3d.pipelines.registration.TransformationEstimationPointToPlane(),
                    o3d.pipelines.registration.ICPConvergenceCriteria(
                        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30
                    ),
                )
                if res.fitness > 0:
                    refined = (res.transformation[:3, :3], res.transformation[:3, 3])
            o3d_s += time.perf_counter() - began
            dpod_s += inst["dpod_s"]
            d = m["diameter"]
            rows.append(
                (
                    adds(m["points"], start, truth) / d,
                    adds(m["points"], dpod, truth) / d,
                    adds(m["points"], refined, truth) / d,
                )
            )
        e = np.array(rows)
        n = len(e)
        print(f"{s['deg']}°/{s['mm']} mm, {n} instances:")
        for name, col, secs in [("start", 0, None), ("dpod", 1, dpod_s), ("Open3D", 2, o3d_s)]:
            v = e[:, col]
            line = (
                f"  {name:7s} ADD-S < 0.1 d {np.mean(v < 0.1):.3f}, < 0.05 d {np.mean(v < 0.05):.3f},"
                f" mean {100 * v.mean():.2f} % of the diameter"
            )
            if secs is not None:
                line += f"; {1e3 * secs / n:.1f} ms per object"
            print(line)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])

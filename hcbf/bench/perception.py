"""Benchmark of the ``rgbd`` perception pipeline on 640x480 RGB-D input, on the CPU.

Input: the person photograph shipped by scikit-image (``skimage.data.astronaut()``, 512x512)
scaled to 480 px high and centred on a 640x480 grey canvas, with a synthetic aligned depth
image (the person at 1.3 m, the background at 2.8 m, 2 mm noise, 3 % random holes). Each
frame shifts the picture by a few pixels (a person swaying), so the pose model works on a
new image every time. The pose model runs in video mode, as in the source.

Stages per frame (wall time, ms): ``pose`` (BlazePose), ``deproject`` (patch depths,
canonical keypoints, bone checks, to the base frame), ``tracking`` (Kalman update),
``body_model`` (prediction to the publish time and spheres), ``encode`` (the wire message),
and ``total``. ``fps`` is frames / wall time of the whole loop, one frame after the other
on one thread (what the source's worker thread does).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from hcbf.bench.machine import machine_info

__all__ = ["bench_input", "run"]

# Rough outline of the person in the 512x512 photo (tests/fixtures/perception/astronaut_labels.json).
_PERSON = [[150, 60], [185, 20], [235, 12], [285, 35], [300, 90], [292, 150], [330, 230], [355, 290], [365, 340],
           [512, 345], [512, 512], [20, 512], [22, 330], [45, 250], [110, 200], [160, 170], [155, 120]]


def bench_input(width: int = 640, height: int = 480, seed: int = 0):
    """(rgb, depth_m, intrinsics) of the benchmark scene."""
    import cv2
    import skimage.data

    from services.perception.deproject import Intrinsics

    photo = skimage.data.astronaut()
    s = height / photo.shape[0]
    side = int(round(photo.shape[1] * s))
    x0 = (width - side) // 2
    rgb = np.full((height, width, 3), 120, np.uint8)
    rgb[:, x0 : x0 + side] = cv2.resize(photo, (side, height), interpolation=cv2.INTER_AREA)[:, : width - x0]
    mask = np.zeros((height, width), np.uint8)
    poly = (np.array(_PERSON, dtype=np.float64) * s + [x0, 0]).round().astype(np.int32)
    cv2.fillPoly(mask, [poly], 1)
    rng = np.random.default_rng(seed)
    depth = np.where(mask > 0, 1.3, 2.8).astype(np.float32) + rng.normal(0, 0.002, (height, width)).astype(np.float32)
    depth[rng.random((height, width)) < 0.03] = 0.0
    K = Intrinsics(600.0, 600.0, (width - 1) / 2, (height - 1) / 2, width, height)
    return rgb, depth, K


def run(frames: int = 300, width: int = 640, height: int = 480, warmup: int = 10) -> dict:
    import pinocchio as pin

    from services.perception.pose import make_pose_model
    from services.perception.rgbd.frame import RgbdFrame, check_frame
    from services.perception.rgbd.pipeline import RgbdPipeline, StageTimes
    from shared.wire import encode

    rgb0, depth0, K = bench_input(width, height)
    model = make_pose_model("mediapipe", static_image_mode=False)
    # camera 1.6 m in front of the base
    T = pin.SE3(pin.exp3(np.array([-np.pi / 2, 0.0, 0.0])), np.array([1.6, 0.0, 0.9])).homogeneous
    pipe = RgbdPipeline(model, T)
    stages: dict[str, list[float]] = {k: [] for k in ("pose", "deproject", "tracking", "body_model", "encode", "total")}
    found = 0
    spheres = 0
    t_start = None
    base_ns = time.time_ns()
    for i in range(warmup + frames):
        if i == warmup:
            t_start = time.perf_counter()
        dx = int(round(6 * np.sin(i / 9.0)))
        rgb = np.roll(rgb0, dx, axis=1)
        depth = np.roll(depth0, dx, axis=1)
        stamp = base_ns + int(i * 1e9 / 30)
        t0 = time.perf_counter()
        frame = RgbdFrame(stamp, rgb, depth, K)
        check_frame(frame)
        times = StageTimes()
        dets = pipe.detections(frame, times)
        t1 = time.perf_counter()
        pipe.tracker.update(stamp, dets)
        t2 = times.add("tracking", t1)
        out = pipe.frame(stamp + 5_000_000)
        t3 = times.add("body_model", t2)
        encode(replace(out, header=replace(out.header, seq=i)))
        times.add("encode", t3)
        total = (time.perf_counter() - t0) * 1e3
        if i >= warmup:
            for k, v in times.ms.items():
                stages[k].append(v)
            stages["total"].append(total)
            found += bool(dets)
            spheres += out.k
    wall = time.perf_counter() - t_start
    model.close()
    return {
        "fps": frames / wall,
        "stages_ms": {k: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99))} for k, v in stages.items()},
        "frames": frames,
        "input": {"width": width, "height": height, "image": "skimage.data.astronaut() on a grey canvas, synthetic depth"},
        "pose_model": f"mediapipe {getattr(model, 'version', '?')} BlazePose full (model_complexity=1), video mode",
        "person_found_fraction": found / frames,
        "spheres_per_frame": spheres / frames,
        "machine": machine_info(),
    }

"""``hcbf calibrate``: eye-on-base calibration of the perception camera (writes the extrinsic file).

Sub-commands (docs/perception.md, "Calibration"):

* ``board --out board.png``: the ChArUco board to print (and mount on the flange).
* ``capture --samples DIR``: live: the camera of the perception config (``--config`` /
  ``--set``, e.g. ``--set camera.device=realsense`` or ``--set source=zed``) and the joint
  angles from the robot bridge's ``robot/state`` on the bus; Enter takes a sample (``--auto``:
  whenever the board is seen and the flange turned by 8 degrees or more since every sample so far).
  Then solves, like ``solve``.
* ``solve --samples DIR [--out FILE]``: detects the board in the captured images, solves the
  eye-to-hand problem and writes the extrinsic file (default: the perception config's
  ``extrinsic_path``, ``calibration/camera_to_base.yaml``).
* ``synthetic [--render]``: a self-check with a known ground truth (board poses with pixel
  noise, or rendered board images), reports the errors.

Exit codes: 0 done, 2 bad option / too few usable samples / missing camera or robot state.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from shared.jsonio import write_json_atomic


def _board_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("board (must match the printed board)")
    g.add_argument("--squares-x", type=int, default=5, help="squares along x")
    g.add_argument("--squares-y", type=int, default=7, help="squares along y")
    g.add_argument("--square", type=float, default=0.04, help="square side, m (measure the print)")
    g.add_argument("--marker", type=float, default=0.03, help="marker side, m")
    g.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (OpenCV name)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="eye-on-base camera calibration with a ChArUco board (writes the extrinsic)")
    csub = p.add_subparsers(dest="calibrate", metavar="STEP")
    csub.required = True

    b = csub.add_parser("board", help="write the ChArUco board image to print")
    b.add_argument("--out", required=True, help="image file to write (PNG)")
    b.add_argument("--dpi", type=float, default=300.0, help="print resolution, dots per inch")
    _board_args(b)
    b.set_defaults(func=_board)

    c = csub.add_parser("capture", help="capture samples (camera + robot state over the bus), then solve")
    c.add_argument("--samples", required=True, help="directory for the images and samples.json")
    c.add_argument("--count", type=int, default=15, help="samples to take")
    c.add_argument("--auto", action="store_true", help="take samples automatically (board seen, flange turned)")
    c.add_argument("--config", default=None, help="perception config file (camera, bus, extrinsic_path)")
    c.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one perception config key (repeatable), e.g. camera.device=realsense")
    c.add_argument("--out", default=None, help="extrinsic file (default: the config's extrinsic_path)")
    c.add_argument("--method", default="park", help="tsai | park | horaud | andreff | daniilidis")
    c.add_argument("--timeout", type=float, default=10.0, help="s to wait for the first robot state")
    _board_args(c)
    c.set_defaults(func=_capture)

    s = csub.add_parser("solve", help="solve from captured samples and write the extrinsic file")
    s.add_argument("--samples", required=True, help="directory written by capture")
    s.add_argument("--out", default=None, help="extrinsic file (default: calibration/camera_to_base.yaml)")
    s.add_argument("--method", default="park", help="tsai | park | horaud | andreff | daniilidis")
    s.add_argument("--json", dest="json_out", default=None, help="also write the report as JSON")
    s.set_defaults(func=_solve)

    y = csub.add_parser("synthetic", help="self-check against a known ground truth")
    y.add_argument("--views", type=int, default=20, help="board poses")
    y.add_argument("--noise-px", type=float, default=0.3, help="corner noise, px std (not with --render)")
    y.add_argument("--render", action="store_true", help="render board images and detect them")
    y.add_argument("--seed", type=int, default=0, help="random seed of the poses and the noise")
    y.add_argument("--method", default="park", help="tsai | park | horaud | andreff | daniilidis")
    y.add_argument("--json", dest="json_out", default=None, help="also write the report as JSON")
    _board_args(y)
    y.set_defaults(func=_synthetic)


def _spec(args: argparse.Namespace):
    from services.perception.calibration.board import BoardSpec

    spec = BoardSpec(args.squares_x, args.squares_y, args.square, args.marker, args.dictionary)
    spec.validate()
    return spec


def _fail(msg: str) -> int:
    print(f"hcbf calibrate: {msg}", file=sys.stderr)
    return 2


def _board(args: argparse.Namespace) -> int:
    import cv2

    from services.perception.calibration.board import board_image

    try:
        spec = _spec(args)
    except ValueError as exc:
        return _fail(str(exc))
    img = board_image(spec, px_per_m=args.dpi / 0.0254)
    if not cv2.imwrite(args.out, img):
        return _fail(f"cannot write {args.out}")
    w, h = spec.size_m
    print(f"hcbf calibrate: board {spec.squares_x}x{spec.squares_y} ({w * 100:.1f} x {h * 100:.1f} cm at "
          f"{args.dpi:g} dpi) written to {args.out}; print at 100 % and measure a square")
    return 0


def _write(result, report: dict, out: str, camera: str) -> None:
    from services.perception.calibration.extrinsic import save_extrinsic

    save_extrinsic(out, result.T_base_camera, camera=camera, method=result.method, samples=result.samples,
                   residual_mm_rms=round(result.rms_m * 1e3, 4), residual_deg_rms=round(result.rms_deg, 5),
                   reprojection_px_rms=round(result.reprojection_px, 4),
                   T_flange_board=result.T_flange_board.tolist())
    print(f"hcbf calibrate: {len(report['used'])}/{report['samples']} samples used ({len(report['skipped'])} "
          f"without a board); {result.method}: chain residual {result.rms_m * 1e3:.2f} mm / {result.rms_deg:.3f} deg "
          f"rms, reprojection {result.reprojection_px:.2f} px rms")
    t = result.T_base_camera[:3, 3]
    print(f"hcbf calibrate: camera at [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m in the base frame; "
          f"extrinsic written to {out}")


def _solve(args: argparse.Namespace) -> int:
    from services.perception.calibration import CalibrationError
    from services.perception.calibration.samples import solve_samples
    from services.perception.config import DEFAULT_EXTRINSIC

    try:
        result, report = solve_samples(args.samples, method=args.method)
    except CalibrationError as exc:
        return _fail(str(exc))
    _write(result, report, args.out or DEFAULT_EXTRINSIC, camera=f"samples {args.samples}")
    if args.json_out:
        write_json_atomic(args.json_out, report)
    return 0


def _camera(cfg):
    """(grab() -> RGB image or None, Intrinsics, distortion, close()) of the config's camera."""
    from services.perception.deproject import Intrinsics
    from services.perception.rgbd.devices import make_device
    from services.perception.sources.base import SourceError

    if cfg.source == "zed":
        from services.perception.sources.zed import _enum, import_sl

        sl = import_sl()
        init = sl.InitParameters()
        init.camera_resolution = _enum(sl, "RESOLUTION", cfg.zed.resolution, "resolution")
        init.camera_fps = int(cfg.zed.fps)
        init.depth_mode = _enum(sl, "DEPTH_MODE", "NONE", "depth_mode")
        if cfg.zed.serial_number:
            init.set_from_serial_number(int(cfg.zed.serial_number))
        cam = sl.Camera()
        err = cam.open(init)
        if err != sl.ERROR_CODE.SUCCESS:
            raise SourceError(f"ZED camera: cannot open: {err}")
        info = cam.get_camera_information()
        conf = getattr(info, "camera_configuration", info)
        left = conf.calibration_parameters.left_cam
        res = getattr(conf, "resolution", None) or left.image_size
        K = Intrinsics(left.fx, left.fy, left.cx, left.cy, int(res.width), int(res.height))
        mat = sl.Mat()

        def grab():
            if cam.grab() != sl.ERROR_CODE.SUCCESS:
                return None
            cam.retrieve_image(mat, sl.VIEW.LEFT)  # rectified: no distortion
            bgra = mat.get_data()
            return np.ascontiguousarray(bgra[:, :, 2::-1])

        return grab, K, None, cam.close
    dev = make_device(cfg.camera, realtime=False, loop=False)  # a recording: read once, as fast as asked
    dev.start()
    first = None
    for _ in range(50):
        first = dev.read(0.2)
        if first is not None:
            break
    if first is None:
        dev.close()
        raise SourceError(f"camera {dev.detail}: no frame")
    pending = [first]

    def grab():
        f = pending.pop() if pending else dev.read(1.0)
        return None if f is None else f.color

    return grab, first.intrinsics, None, dev.close


def _capture(args: argparse.Namespace) -> int:
    from services.perception.calibration import CalibrationError
    from services.perception.calibration.samples import capture_samples, solve_samples
    from services.perception.config import PerceptionConfig
    from services.perception.sources.base import SourceError
    from shared.bus import Bus, BusError
    from shared.config import ConfigError, load_config
    from shared.wire import Keys, RobotState, WireError, decode

    try:
        cfg = load_config(PerceptionConfig, args.config, args.overrides)
        spec = _spec(args)
    except (ConfigError, ValueError) as exc:
        return _fail(str(exc))
    try:
        grab, K, dist, close = _camera(cfg)
    except SourceError as exc:
        return _fail(str(exc))
    try:
        with Bus(cfg.bus, identity="monitor") as bus:
            latest = bus.latest(Keys(cfg.bus.cell).robot_state)
            if latest.wait(timeout=args.timeout) is None:
                return _fail(f"no robot state on {Keys(cfg.bus.cell).robot_state} within {args.timeout:g} s "
                             "(is the robot bridge running?)")

            def robot_q():
                r = latest.get()
                if r is None:
                    return None
                try:
                    msg = decode(r.payload, RobotState)
                except WireError:
                    return None
                if float(np.max(np.abs(msg.dq))) > 0.01:  # moving: the image and q would disagree
                    return None
                return msg.q

            def enter() -> bool:
                try:
                    line = input("move the robot, then Enter to take a sample (q + Enter to finish): ")
                except EOFError:
                    return False
                return line.strip().lower() != "q"

            trigger = None if args.auto else enter
            if args.auto:
                time.sleep(0.5)
            n = capture_samples(grab, robot_q, args.samples, K, spec, count=args.count, trigger=trigger,
                                distortion=dist)
    except BusError as exc:
        return _fail(str(exc))
    finally:
        close()
    print(f"hcbf calibrate: {n} samples in {args.samples}")
    try:
        result, report = solve_samples(args.samples, method=args.method)
    except CalibrationError as exc:
        return _fail(str(exc))
    _write(result, report, args.out or cfg.extrinsic_path, camera=cfg.source if cfg.source == "zed" else cfg.camera.device)
    return 0


def synthetic_check(views: int = 20, noise_px: float = 0.3, render: bool = False, seed: int = 0, method: str = "park",
                    spec=None) -> dict:
    """Calibrate against a known ground truth; the errors of the OpenCV solve and the refined one."""
    import pinocchio as pin

    from services.perception.calibration.board import BoardSpec, board_image, detect_board
    from services.perception.calibration.hand_eye import pose_error, solve_eye_to_hand
    from services.perception.calibration.synthetic import look_at_board, render_board_view, synthetic_views
    from services.perception.deproject import Intrinsics

    spec = spec or BoardSpec()
    rng = np.random.default_rng(seed)
    K = Intrinsics(700.0, 700.0, 639.5, 359.5, 1280, 720)  # a ZED 2i / RealSense-like HD camera
    X = pin.SE3(pin.exp3(np.array([2.2, -0.2, 0.3])), np.array([1.3, 0.25, 0.9]))  # camera -> base, ground truth
    Y = pin.SE3(pin.exp3(np.array([0.05, -0.1, 0.8])), np.array([0.01, -0.04, 0.05]))  # flange -> board
    robot_noise_m, robot_noise_deg = 1e-4, 0.01  # FR3 pose repeatability +-0.1 mm
    if render:
        tex = board_image(spec)
        A, B, obs = [], [], []
        tries = 0
        while len(A) < views and tries < 10 * views:
            tries += 1
            Bt = look_at_board(rng, spec)
            img = render_board_view(spec, K, Bt, rng, texture=tex)
            o = detect_board(img, spec, K)
            if o is None:
                continue
            noise = pin.SE3(pin.exp3(np.radians(rng.normal(0, robot_noise_deg, 3))), rng.normal(0, robot_noise_m, 3))
            A.append((X * pin.SE3(Bt) * Y.inverse() * noise).homogeneous)
            B.append(o.T_cam_board)
            obs.append(o)
    else:
        A, B, obs, _ = synthetic_views(rng, views, X.homogeneous, Y.homogeneous, K, spec, pixel_noise=noise_px,
                                       robot_noise_m=robot_noise_m, robot_noise_deg=robot_noise_deg)
    plain = solve_eye_to_hand(A, B, method=method, refine=False)
    refined = solve_eye_to_hand(A, B, method=method, observations=obs, K=K)
    e0, e1 = pose_error(plain.T_base_camera, X.homogeneous), pose_error(refined.T_base_camera, X.homogeneous)
    return {
        "views": len(A),
        "input": "rendered images" if render else f"corner noise {noise_px} px",
        "robot_noise": {"mm": robot_noise_m * 1e3, "deg": robot_noise_deg},
        method: {"error_mm": e0[0] * 1e3, "error_deg": e0[1]},
        refined.method: {"error_mm": e1[0] * 1e3, "error_deg": e1[1], "reprojection_px": refined.reprojection_px},
    }


def _synthetic(args: argparse.Namespace) -> int:
    from services.perception.calibration import CalibrationError

    try:
        spec = _spec(args)
        report = synthetic_check(args.views, args.noise_px, args.render, args.seed, args.method, spec)
    except (CalibrationError, ValueError) as exc:
        return _fail(str(exc))
    if args.json_out:
        write_json_atomic(args.json_out, report)
    print(json.dumps(report, indent=2))
    return 0

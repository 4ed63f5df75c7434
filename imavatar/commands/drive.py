"""`imavatar drive`: an avatar follows the face of a video (or a webcam), headless.

Per frame: the face mesh (a persistent mediapipe process), the per-frame fit of the driver's head,
retargeting onto the avatar, and the viewer's mesh view of the avatar beside the input frame
(imavatar/drive for the first three; this module adds the picture and the files).
"""
from __future__ import annotations

from ._options import add_config_arguments, add_trust_option, config_from_args

HELP = "drive an avatar with the face in a video or a webcam: fitted parameters, retargeted ones, a side-by-side mp4"
OPTIONS = ("identity_frames", "smooth", "fit.iters", "fit.tracking.iters", "fit.dense_weight", "retarget.mode",
           "retarget.expression_scale", "retarget.neutral_seconds", "filter.min_cutoff", "filter.beta")  # DriveConfig's
RENAME = {"fit.iters": "fit_iters", "fit.tracking.iters": "identity_iters", "fit.dense_weight": "dense_weight"}
VIDEO = "driven.mp4"


def defaults():
    from ..drive.driver import DriveConfig
    return DriveConfig()


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", metavar="CKPT",
                        help="the avatar: a checkpoint of `imavatar train`, builtin:K or a FLAME model .pkl/.npz")
    parser.add_argument("--source", required=True, metavar="VIDEO|webcam|webcam:N",
                        help="a video file (every frame), or a camera (the newest frame: latency does not grow)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="DIR/flame_params.json, retargeted.json, driven.mp4, timing.json, image/, mask/")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--driver-subject", default=None, metavar="builtin:space|builtin:K",
                     help="the head the driver's face is fitted with (default builtin:space, its shape fitted)")
    who.add_argument("--flame", default=None, metavar="generic_model.pkl",
                     help="fit the driver with your FLAME model (for avatars trained with FLAME)")
    add_driver_options(parser)
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="stop after N frames")
    parser.add_argument("--no-images", action="store_true",
                        help="skip DIR/image and DIR/mask (then `imavatar render --data DIR` cannot replay it)")
    parser.add_argument("--no-video", action="store_true",
                        help="skip driven.mp4 (the mesh view is still drawn and timed: the live path without "
                             "the recording's encoder)")
    parser.add_argument("--mesh-res", type=int, default=64,
                        help="checkpoints: marching-cubes grid of the mesh view (default 64)")
    parser.add_argument("--mediapipe-python", default=None, metavar="PATH",
                        help="interpreter with mediapipe==0.10.21 (default: this one or .venv-preprocess)")
    add_trust_option(parser)
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier output of this command")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_driver_options(parser) -> None:
    """--driver-data, --focal and DriveConfig's flags (also the viewer's, with its --drive)."""
    parser.add_argument("--driver-data", default=None, metavar="DIR",
                        help="a dataset of the driver from `imavatar preprocess`: its shape instead of a batch fit "
                             "of the first frames")
    parser.add_argument("--focal", type=float, default=None,
                        help="camera focal length / the frame's shorter side (default 1.1: a webcam)")
    add_config_arguments(parser, defaults(), rename=RENAME, only=OPTIONS)


class MeshView:
    """The viewer's headless mesh view of the avatar (the same pixels as its window), size x size."""

    def __init__(self, src: str, size: int, mesh_res: int, trust: bool):
        from viewer.camera import OrbitCamera, framing_focal
        from viewer.checkpoint import open_source
        from viewer.headless import HeadlessViewer

        self.source = open_source(src, None, mesh_res, trust=trust)
        try:
            self.camera = OrbitCamera(focal=framing_focal(self.source.mesh().vertices))
            self.viewer = HeadlessViewer(self.source, (size, size))
        except BaseException:
            self.source.close()
            raise

    def render(self, expression, pose):
        """-> [size, size, 3] uint8"""
        from viewer.params import AvatarState

        return self.viewer.render(AvatarState(expression, pose), self.camera, "mesh")

    def close(self) -> None:
        self.source.close()


def _check(args) -> None:
    from ..errors import ImavatarError

    if args.max_frames is not None and args.max_frames < 1:
        raise ImavatarError(f"--max-frames must be >= 1, got {args.max_frames}")
    if not 16 <= args.mesh_res <= 512:
        raise ImavatarError(f"--mesh-res: expected 16..512, got {args.mesh_res}")


def run(args) -> int:
    from pathlib import Path

    import torch

    from ..drive.driver import Driver
    from ..drive.identity import DEFAULT_FOCAL, camera_intrinsics, driver_head, identity_from_data, pixel_intrinsics
    from ..drive.record import DriveRecord, prepare_out
    from ..drive.sources import open_frames
    from ..drive.stream import FaceMeshStream

    _check(args)
    cfg = config_from_args(args, defaults()).check()
    torch.set_num_threads(1)  # the per-frame work is many tiny tensors: threads only add synchronisation
    out = Path(args.out)
    # a missing camera or face mesh fails before anything is loaded or written
    with open_frames(args.source, args.max_frames) as frames, FaceMeshStream(args.mediapipe_python) as mesh:
        head = driver_head(args.driver_subject, args.flame)
        identity = identity_from_data(head, args.driver_data) if args.driver_data else None
        W, H = frames.size
        intrinsics = camera_intrinsics(W, H, args.focal or DEFAULT_FOCAL)
        if out.exists() and not args.overwrite:
            prepare_out(out, False)  # refuse a folder in use before the avatar loads (an empty one is kept)
        view = MeshView(args.checkpoint, H, args.mesh_res, args.trust_checkpoint)
        try:
            prepare_out(out, args.overwrite)
            meta = {"source": frames.name, "avatar": args.checkpoint, "driver_subject": head.subject,
                    "keypoints": head.convention, "identity": identity.source if identity else "batch fit",
                    "mode": cfg.retarget.mode, "expression_scale": cfg.retarget.expression_scale,
                    "smooth": cfg.smooth, "global_rotation": "fixed to zero; the neck carries the head rotation"}
            record = DriveRecord(out, (W, H), intrinsics, meta, images=not args.no_images)
            driver = Driver(head, pixel_intrinsics(intrinsics, W, H), cfg, identity, detector=mesh,
                            progress=not args.quiet)
            meta["dense_points"] = 0 if driver.dense is None else len(driver.dense.point)  # in the expression pass
            summary, paths = _drive(frames, mesh, driver, view, record, args)
        finally:
            view.close()
    print(f"{summary['frames']} frames ({summary['frames_with_face']} with a face) at {summary['fps']:.1f} fps; "
          f"capture to output {summary['capture_to_output_ms']['mean']:.1f} ms mean (frames fitted one by one)")
    for p in paths:
        print(f"  {p}")
    return 0


def _drive(frames, mesh, driver, view, record, args):
    """The loop: read, step the driver, render the steps it completes, record them -> (summary, paths).
    Ctrl-C keeps the frames done (written as at the end) and then stops."""
    import os
    import time

    import numpy as np
    from tqdm import tqdm

    from ..errors import ImavatarError
    from ..video_writer import VideoWriter

    out = record.out
    partial = out / f"partial.{VIDEO}"  # renamed to driven.mp4 once complete
    video = None if args.no_video else VideoWriter(partial, fps=frames.fps)
    held, masks = {}, {}  # source index -> Captured / person mask, until the frame's step comes
    bar = tqdm(total=frames.frame_count, unit="frame", desc="driving", disable=args.quiet)
    t_start = time.perf_counter()

    def finish() -> list:
        """Write what the frames done so far give; -> the paths."""
        bar.close()
        if video is not None:
            video.close()
        if not any(s.found for s in record.steps):
            partial.unlink(missing_ok=True)
            if record.steps:
                raise ImavatarError(f"--source {frames.name}: no face detected in any of its "
                                    f"{len(record.steps)} frames; nothing written but the input frames")
            return []
        extra = {"identity_fit_ms": driver.calibration_ms, "worker_python": mesh.python, "video": video is not None,
                 "load_average": list(os.getloadavg()), "cpus": os.cpu_count()}
        paths = record.finish(driver.identity.shape, time.perf_counter() - t_start, extra)
        if video is not None:
            os.replace(partial, out / VIDEO)
            paths.append(out / VIDEO)
        return paths

    try:
        while True:
            cap = frames.read()
            steps = driver.step(cap.image, cap.time, cap.index) if cap is not None else driver.flush()
            shown = []
            for step in steps:  # the output first: the video and the masks below are only for the record
                t0 = time.perf_counter()
                src = cap if cap is not None and step.index == cap.index else held[step.index]
                picture = view.render(step.expression, step.pose)
                done = time.perf_counter()
                shown.append((step, src, (done - t0) * 1000, (done - src.arrival) * 1000))
                if video is not None:
                    video.add(np.concatenate([src.image, picture], 1))
            if cap is not None:
                held[cap.index] = cap
                if record.images:
                    masks[cap.index] = mesh.segment_last()
            for step, src, render_ms, latency_ms in shown:
                held.pop(step.index)
                record.add(step, src.capture_ms, render_ms, latency_ms, src.image, masks.pop(step.index, None))
                bar.update(1)
            bar.set_postfix_str("calibrating" if driver.calibrating else "")
            if cap is None:
                break
    except KeyboardInterrupt:
        finish()
        print(f"interrupted: wrote the {len(record.steps)} frames done to {out} ({len(held)} frames held for "
              "the identity's batch fit are left out)")
        raise
    except BaseException:
        bar.close()
        if video is not None:
            video.close()
        partial.unlink(missing_ok=True)  # no half video beside a failed run
        raise
    paths = finish()
    return record.summary, paths

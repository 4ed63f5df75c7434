"""imavatar render: implicit renders of an avatar driven by a parameter sequence."""
from __future__ import annotations

from ._options import add_set_option, add_trust_option

HELP = "render RGB and normal images for a sequence of expression/pose parameters (any subject's json)"


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", help="RUN/ckpt.pt")
    parser.add_argument("--data", required=True, help="dataset folder, or a sequence folder with flame_params.json "
                        "(another subject's parameters give cross-reenactment)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--out", required=True, help="output folder (rgb/, normal/)")
    parser.add_argument("--video", help="also write an mp4 (needs imageio-ffmpeg)")
    parser.add_argument("--res", type=int, help="image size in pixels (square; default: the training resolution)")
    add_set_option(parser, "override a parameter by name in every frame of the sequence, e.g. jaw_pitch=0.3")
    parser.add_argument("--own-camera", action="store_true",
                        help="use the avatar's default camera instead of the sequence's cameras")
    parser.add_argument("--tracer", default="fast", choices=["fast", "dense"],
                        help="sphere tracer of surface avatars (volumetric ones use their own renderer)")
    parser.add_argument("--max-frames", type=int)
    parser.add_argument("--device", default="auto")
    add_trust_option(parser)


def run(args) -> int:
    from pathlib import Path

    import numpy as np
    import torch
    from PIL import Image
    from tqdm import tqdm

    from imavatar.data.camera import default_world_mat, intrinsics_matrix
    from imavatar.data.locate import open_split
    from imavatar.errors import ImavatarError
    from imavatar.methods import make_renderer
    from imavatar.morphable.named import parse_sets, with_sets
    from imavatar.render.renderer import render_image
    from imavatar.train.model_io import load_trained_avatar, resolve_device
    from imavatar.train.validation import normals_to_rgb, to_uint8
    from imavatar.video_writer import VideoWriter

    sets = parse_sets(args.set)  # before loading anything: a typo fails fast
    device = resolve_device(args.device)
    trained = load_trained_avatar(args.checkpoint, trust=args.trust_checkpoint, device=device)
    avatar = trained.avatar
    res = args.res or int(trained.config["resolution"])
    sp = open_split(args.data, args.split)
    items = sp.items[: args.max_frames] if args.max_frames else sp.items
    renderer = make_renderer(avatar, args.tracer, trained.tracer)
    out = Path(args.out)
    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "normal").mkdir(parents=True, exist_ok=True)
    video = VideoWriter(args.video, fps=25) if args.video else None
    if args.own_camera and trained.intrinsics is None:
        raise ImavatarError(f"{args.checkpoint}: records no training camera; drop --own-camera")
    own_intr = torch.as_tensor(trained.intrinsics) if args.own_camera else None
    for i, (s, f) in enumerate(tqdm(items, desc="render")):
        seq = sp.sequences[s]
        fr = seq.frames[f]
        if args.own_camera:
            world_mat, K = default_world_mat(), intrinsics_matrix(own_intr, res)
        else:
            world_mat = torch.as_tensor(fr.world_mat, dtype=torch.float32)
            K = intrinsics_matrix(torch.as_tensor(seq.intrinsics, dtype=torch.float32), res)
        expression, pose = with_sets(fr.expression, fr.pose, sets)
        cond = avatar.condition(expression[None].to(device), pose[None].to(device))
        img = render_image(avatar, cond, world_mat, K, res, res, renderer=renderer)
        rgb = to_uint8(img["rgb"])
        Image.fromarray(rgb).save(out / "rgb" / f"{i + 1:05d}.png")
        Image.fromarray(normals_to_rgb(img["normal"], img["mask"])).save(out / "normal" / f"{i + 1:05d}.png")
        if video is not None:
            video.add(np.concatenate([rgb, normals_to_rgb(img["normal"], img["mask"])], 1))
    if video is not None:
        video.close()
    print(f"rendered {len(items)} frames to {out}")
    return 0

"""`imavatar head`: write a posed morphable head mesh with vertex colours."""
from __future__ import annotations

import argparse
from pathlib import Path

from ._options import add_legacy_param_flags, add_set_option, param_sets

HELP = "write a posed morphable head (built-in subject, your FLAME model or a dataset's fitted head) as .ply, .obj or .glb"
FORMATS = (".ply", ".obj", ".glb")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--subject", default=None, metavar="SUBJECT",
                     help="builtin:K (default builtin:0) or a FLAME model / head spec file (.pkl or .npz)")
    src.add_argument("--flame", default=None, metavar="PATH", help="your FLAME model (generic_model.pkl or .npz)")
    src.add_argument("--data", default=None, metavar="DIR",
                     help="the head a dataset records (its subject and fitted shape_params), as training builds it")
    add_set_option(parser, "set an expression coefficient or pose component by name, e.g. expr0=2.5 jaw_pitch=0.3")
    add_legacy_param_flags(parser)
    parser.add_argument("--canonical-pose", action="store_true",
                        help="start from IMAvatar's canonical pose (jaw opened 0.2 rad) instead of FLAME's rest pose; "
                             "--set jaw_pitch overrides its jaw")
    parser.add_argument("--no-scale", action="store_true", help="write FLAME units (metres) instead of the x4 scale")
    parser.add_argument("--out", required=True, metavar="PATH", help="output mesh: .ply, .obj or .glb")


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch
    import trimesh

    from ..errors import ImavatarError
    from ..morphable import FLAME_SCALE, N_EXPR, N_POSE, MorphableHead, canonical_pose
    from ..morphable.named import with_sets
    from ..morphable.subject import resolve_subject

    out = Path(args.out)
    if out.suffix.lower() not in FORMATS:
        raise ImavatarError(f"--out {out}: expected a file ending in {', '.join(FORMATS)}")
    pose = canonical_pose() if args.canonical_pose else torch.zeros(N_POSE)
    expression, pose = with_sets(torch.zeros(N_EXPR), pose, param_sets(args))
    if args.data is not None:
        from ..data.locate import open_split
        from ..train.trainer import training_subject
        spec, _ = training_subject(open_split(args.data, "train"), None, None)
    else:
        spec = resolve_subject(args.subject, args.flame)
    head = MorphableHead(spec, scale=1.0 if args.no_scale else FLAME_SCALE)
    with torch.no_grad():
        verts = head(expression[None], pose[None]).vertices[0].numpy()
    colors = head.colors.numpy()
    rgba = np.concatenate([np.round(255 * np.clip(colors, 0, 1)), np.full((len(colors), 1), 255)], 1)
    mesh = trimesh.Trimesh(verts, spec.faces, vertex_colors=rgba.astype(np.uint8), process=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        mesh.export(out)
    except OSError as err:
        raise ImavatarError(f"--out {out}: cannot write ({err.strerror or err})") from None
    print(f"wrote {out} ({spec.name}: {len(verts)} vertices, {len(spec.faces)} faces)")
    if not spec.has_landmarks:
        print(f"note: {spec.missing_landmarks('keypoint metrics and preprocessing')}")
    return 0

"""imavatar export: an animatable glTF (skeleton, expression morph targets, pose correctives)."""
from __future__ import annotations

from ._options import add_trust_option

HELP = "export the avatar as an animatable glTF (.glb): skeleton, expression morph targets, colours"


def add_arguments(parser) -> None:
    parser.add_argument("source", help="RUN/ckpt.pt, builtin:K or a FLAME model file (exported as itself)")
    parser.add_argument("--out", required=True, help="the .glb file; a .rig.json sidecar is written beside it")
    parser.add_argument("--res", type=int, default=256, help="marching-cubes grid resolution (checkpoints)")
    parser.add_argument("--expressions", type=int, default=50, help="number of expression morph targets")
    parser.add_argument("--texture", choices=("vertex", "uv"), default="vertex",
                        help="vertex colours, or a UV texture (xatlas unwrap)")
    parser.add_argument("--texture-size", type=int, default=1024, help="UV texture width and height")
    parser.add_argument("--pose-correctives", choices=("morph", "none"), default="morph",
                        help="36 pose-corrective morph targets driven by the joint rotations (see the sidecar)")
    parser.add_argument("--decimate", type=int, metavar="FACES", help="decimate to about this many faces")
    parser.add_argument("--animation", metavar="FLAME_PARAMS", help="flame_params.json (or its folder): "
                        "adds keyframed morph weights and joint rotations at 25 fps")
    parser.add_argument("--device", default="auto")
    add_trust_option(parser)


def run(args) -> int:
    from imavatar.export.pipeline import ExportOptions, export_avatar

    opts = ExportOptions(res=args.res, expressions=args.expressions, texture=args.texture,
                         texture_size=args.texture_size, correctives=args.pose_correctives,
                         decimate=args.decimate, animation=args.animation, trust=args.trust_checkpoint,
                         device="cpu" if args.source.startswith("builtin") else args.device)
    r = export_avatar(args.source, args.out, opts)
    print(f"wrote {r.glb} ({r.vertices} vertices, {r.faces} faces, {r.targets} morph targets; "
          f"largest skinning weight beyond the top 4: {r.max_dropped_weight:.2g}) and {r.sidecar}")
    return 0

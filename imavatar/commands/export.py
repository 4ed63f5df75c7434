"""imavatar export: an animatable glTF (skeleton, expression morph targets, pose correctives), web-sized by
default (decimated, a baked texture and normal map), and a self-contained web page with sliders."""
from __future__ import annotations

from dataclasses import replace

from ._options import MESH_RES_WHY, add_config_arguments, add_deprecated_alias, add_trust_option, config_from_args

HELP = "export the avatar as an animatable glTF (.glb) or a web page: skeleton, expression morph targets, texture"
FACES_WHY = "the export is decimated by default; --faces N sets the size, --full keeps every face"


def add_arguments(parser) -> None:
    parser.add_argument("source", help="RUN/ckpt.pt, builtin:K or a FLAME model file (exported as itself)")
    parser.add_argument("--out", required=True,
                        help="the .glb file (a .rig.json sidecar is written beside it), or a self-contained .html page")
    from imavatar.export.pipeline import ExportOptions
    add_config_arguments(parser, ExportOptions(), skip=("device", "progress", "trust"))
    add_deprecated_alias(parser, "--res", "--mesh-res", MESH_RES_WHY)
    add_deprecated_alias(parser, "--decimate", "--faces", FACES_WHY)
    parser.add_argument("--device", default="auto")
    add_trust_option(parser)


def run(args) -> int:
    from imavatar.export.pipeline import ExportOptions, export_avatar

    opts = replace(config_from_args(args, ExportOptions()), trust=args.trust_checkpoint,
                   device="cpu" if args.source.startswith("builtin") else args.device)
    r = export_avatar(args.source, args.out, opts)
    wrote = [f"{p}" for p in (r.glb, r.sidecar, r.html) if p is not None]
    print(f"wrote {', '.join(wrote)}: {r.glb_bytes / 1e6:.1f} MB glTF, {r.vertices} vertices, {r.faces} faces, "
          f"{r.targets} morph targets, {r.texture}; largest skinning weight beyond the top 4: "
          f"{r.max_dropped_weight:.2g}")
    return 0

"""imavatar mesh: the avatar's mesh for any expression and pose."""
from __future__ import annotations

from ._options import add_legacy_param_flags, add_mesh_res_option, add_set_option, add_trust_option, param_sets

HELP = "extract the avatar's mesh (marching cubes) and pose it with the learned deformation"


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", help="RUN/ckpt.pt")
    parser.add_argument("--out", required=True, help="mesh file (.ply, .obj, .glb); a folder with --sequence")
    add_set_option(parser, "set an expression coefficient or pose component by name, e.g. expr0=2.5 jaw_pitch=0.3 "
                           "(zero elsewhere; with --frame/--sequence it overrides the frames' value)")
    add_legacy_param_flags(parser)
    parser.add_argument("--frame", type=int, help="take expression and pose of this frame of --data")
    parser.add_argument("--data", help="dataset folder or flame_params.json sequence folder (with --frame/--sequence)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--sequence", action="store_true", help="one mesh per frame of --data/--split")
    parser.add_argument("--canonical", action="store_true", help="the canonical mesh (zero expression, jaw 0.2 rad)")
    add_mesh_res_option(parser, 256, "marching-cubes grid resolution")
    parser.add_argument("--device", default="auto")
    add_trust_option(parser)


def run(args) -> int:
    from pathlib import Path

    import torch

    from imavatar.errors import ImavatarError
    from imavatar.extract.avatar_mesh import AvatarGeometry
    from imavatar.morphable import N_EXPR, N_POSE
    from imavatar.morphable.named import with_sets
    from imavatar.train.model_io import load_trained_avatar, resolve_device

    sets = param_sets(args)  # before loading anything: a typo fails fast
    if args.canonical and sets:
        raise ImavatarError("--canonical: the canonical mesh has zero expression and the canonical pose; "
                            "drop --set (or --expression/--pose), or leave out --canonical")
    trained = load_trained_avatar(args.checkpoint, trust=args.trust_checkpoint, device=resolve_device(args.device))
    avatar = trained.avatar
    # surface avatars: one canonical mesh, deformed; volumetric ones: a level set per condition
    geometry = AvatarGeometry(avatar, args.mesh_res, progress=True)
    if args.canonical:
        _export(geometry.canonical(), Path(args.out))
        return 0
    if args.sequence or args.frame is not None:
        if not args.data:
            raise ImavatarError("--frame/--sequence need --data")
        params = [with_sets(e, p, sets) for e, p in _sequence_params(args.data, args.split)]
        if args.sequence:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            for i, (e, p) in enumerate(params):
                cond = avatar.condition(e[None].to(avatar.device), p[None].to(avatar.device))
                _export(geometry.posed(cond), out / f"{i + 1:05d}.ply")
            print(f"wrote {len(params)} meshes to {out}")
            return 0
        if not 0 <= args.frame < len(params):
            raise ImavatarError(f"--frame {args.frame}: the sequence has frames 0..{len(params) - 1}")
        expr, pose = params[args.frame]
    else:
        expr, pose = with_sets(torch.zeros(N_EXPR), torch.zeros(N_POSE), sets)
    cond = avatar.condition(expr[None].to(avatar.device, torch.float32), pose[None].to(avatar.device, torch.float32))
    _export(geometry.posed(cond), Path(args.out))
    return 0


def _sequence_params(data: str, split: str):
    import torch

    from imavatar.data.locate import open_split

    sp = open_split(data, split)
    return [(torch.as_tensor(s.frames[f].expression), torch.as_tensor(s.frames[f].pose))
            for s, f in (sp.frame(i) for i in range(len(sp)))]


def _export(mesh, path) -> None:
    from imavatar.errors import ImavatarError

    if path.suffix.lower() not in (".ply", ".obj", ".glb"):
        raise ImavatarError(f"--out {path}: expected a .ply, .obj or .glb file")
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    print(f"wrote {path} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)")

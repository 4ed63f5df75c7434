"""imavatar eval: metrics of a trained avatar on a dataset split."""
from __future__ import annotations

from ._options import add_trust_option

HELP = ("evaluate a checkpoint (or the head itself) on a dataset split (L1/PSNR/SSIM/LPIPS, silhouette IoU, normals, "
        "keypoints, chamfer, per semantic class)")

# the figures the report puts beside the floor: (label, keys into the metrics dict, comparison); scores where more
# is better compare by their difference ("-"), errors, which scale, by their ratio ("/")
FIGURES = (("face PSNR (dB)", ("face", "psnr"), "-"), ("face SSIM", ("face", "ssim"), "-"),
           ("mask PSNR (dB)", ("mask", "psnr"), "-"), ("mask SSIM", ("mask", "ssim"), "-"),
           ("silhouette IoU", ("silhouette_iou",), "-"), ("normal error (deg)", ("normal_error_deg",), "/"),
           ("chamfer", ("chamfer",), "/"))
VERSUS_NOTE = "vs floor: difference for PSNR, SSIM and IoU (+: above the floor), ratio for errors (below x1: smaller)"


def add_arguments(parser) -> None:
    parser.add_argument("checkpoint", help="RUN/ckpt.pt, or a head (builtin:K, a FLAME .pkl/.npz): the "
                                           "template-only floor, the head posed with the data's parameters")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--split", default="test", help="sequence folder to evaluate (default test)")
    parser.add_argument("--out", required=True, help="metrics JSON path (a markdown table is written beside it)")
    parser.add_argument("--res", type=int, help="image size of the renders in pixels (default: the training "
                                                "resolution; for a head, the data's)")
    parser.add_argument("--tracer", default="fast", choices=["fast", "dense"])
    parser.add_argument("--mesh-res", type=int, default=128,
                        help="marching-cubes grid of the extracted meshes the chamfer distance compares (default 128)")
    parser.add_argument("--max-frames", type=int, help="evaluate at most this many frames (evenly spaced)")
    parser.add_argument("--images", help="also write pred | normals | GT PNGs into this folder")
    parser.add_argument("--ceiling", action="store_true",
                        help="synthetic data (--detail full or volume): also score the avatar with the subject's own "
                             "surface (a volume subject's hair and torso too) baked on grids like its own, what a "
                             "perfectly learned geometry would reach under its learned deformation (template sdf "
                             "starts)")
    parser.add_argument("--ceiling-layers", action="store_true",
                        help="with --ceiling: also the ceiling of each of the subject's layers alone (identity; "
                             "relief and hair; none: the base head), what learning each would be worth")
    parser.add_argument("--floor", action="store_true",
                        help="also score the template-only floor on the same frames (the head the checkpoint was "
                             "trained from, posed with the data's parameters): stored under \"floor\" and reported "
                             "beside each figure")
    parser.add_argument("--device", default="auto")
    add_trust_option(parser)
    parser.add_argument("--quiet", action="store_true")


def metrics_markdown(metrics: dict, title: str) -> str:
    from imavatar.eval.report import binned_table, markdown_table

    rows = [{"region": r, **{k: metrics[r][k] for k in ("l1", "psnr", "ssim", "lpips")}} for r in ("face", "mask")]
    scalars = ("normal_error_deg", "keypoint_error_px", "silhouette_iou", "chamfer", "frames")
    text = [f"# {title}", "", markdown_table(rows), "", markdown_table([{k: metrics.get(k) for k in scalars}]), ""]
    if metrics.get("keypoint_note"):
        text += [f"Note: {metrics['keypoint_note']}.", ""]
    if metrics.get("classes"):
        per_class = [{"class": name, **c} for name, c in metrics["classes"].items()]
        text += ["## by semantic class (the GT pixels of each class)", "",
                 markdown_table(per_class, ["class", "frames", "psnr", "normal_error_deg"]), ""]
    if metrics.get("floor"):
        text += ["## beside the template-only floor (the head posed with the data's parameters)", "",
                 markdown_table(figure_rows(metrics, metrics["floor"])), "", f"{VERSUS_NOTE}.", ""]
    text += detail_markdown(metrics)
    for name, bins in metrics["bins"].items():
        text += [f"## by {name}", "", binned_table(bins, name, ["face_psnr", "normal_error_deg", "keypoint_error_px"]), ""]
    return "\n".join(text)


def figures(metrics: dict) -> list[tuple[str, tuple, str]]:
    """FIGURES and, per semantic class some frame shows, its PSNR and normal error."""
    per_class = [figure for name, c in (metrics.get("classes") or {}).items() if c["frames"]
                 for figure in ((f"{name} PSNR (dB)", ("classes", name, "psnr"), "-"),
                                (f"{name} normal error (deg)", ("classes", name, "normal_error_deg"), "/"))]
    return [*FIGURES, *per_class]


def lookup(metrics: dict, keys: tuple):
    """metrics[k0][k1]...; None where a level is missing."""
    for key in keys:
        metrics = metrics.get(key) if isinstance(metrics, dict) else None
    return metrics


def versus(value, floor, how: str) -> str | None:
    """A figure against the floor's: the difference ("-", e.g. '+2.81') or the ratio ("/", e.g. 'x0.79');
    None where either is missing or the comparison is undefined (inf - inf, a zero floor)."""
    import math

    from imavatar.eval.report import format_value

    if value is None or floor is None or (how == "/" and floor == 0):
        return None
    v = value / floor if how == "/" else value - floor
    if math.isnan(v):
        return None
    return f"x{format_value(v, 3)}" if how == "/" else f"{'-' if v < 0 else '+'}{format_value(abs(v), 3)}"


def figure_rows(metrics: dict, floor: dict) -> list[dict]:
    """{metric, avatar, floor, vs floor} per figure that the avatar's or the floor's metrics have."""
    rows = []
    for label, keys, how in figures(metrics):
        value, base = lookup(metrics, keys), lookup(floor, keys)
        if value is not None or base is not None:
            rows.append({"metric": label, "avatar": value, "floor": base, "vs floor": versus(value, base, how)})
    return rows


def detail_markdown(metrics: dict) -> list[str]:
    """The detail fit and the ceiling (eval/detail_fit.py, eval/ceiling.py), where measured."""
    from imavatar.eval.report import markdown_table

    text = []
    fit = metrics.get("detail_fit")
    if fit:
        sources = [(who, src) for who, src in (("avatar", fit), ("template start", fit.get("template_start"))) if src]
        rows = [{"geometry": who, "layers": layers, **src[layers]}
                for who, src in sources for layers in ("identity", "all_detail")]
        normals = [{"geometry": who, "canonical normal error (deg)": src["normal_error_deg"]} for who, src in sources]
        text += [f"## the subject's own detail ({fit['vertices']} face vertices, truth rms {fit['truth_rms_mm']:.2f} mm)",
                 "", markdown_table(rows), "", markdown_table(normals), ""]
    if metrics.get("ceiling"):
        text += ["## ceiling (the subject's surface on the avatar's grids)", "", markdown_table([metrics["ceiling"]]), ""]
    if metrics.get("ceiling_layers"):
        rows = [{"subject's layers": name, **row} for name, row in metrics["ceiling_layers"].items()]
        text += ["## ceiling by layer (only these layers of the subject on the avatar's grids)", "",
                 markdown_table(rows), ""]
    return text


def is_head(name: str) -> bool:
    """A head spec (builtin:K, FLAME .pkl, head .npz) rather than a checkpoint."""
    return name.startswith("builtin") or name.endswith((".pkl", ".npz"))


def evaluate_head(args) -> dict:
    from imavatar.eval.template import evaluate_template
    from imavatar.morphable.subject import resolve_subject

    return evaluate_template(resolve_subject(args.checkpoint), args.data, args.split, args.res,
                             max_frames=args.max_frames, image_dir=args.images, progress=not args.quiet)


def run(args) -> int:
    from imavatar.data.locate import open_split
    from imavatar.errors import ImavatarError
    from imavatar.eval.ceiling import layer_ceilings, with_subject_surface
    from imavatar.eval.detail_fit import detail_fit, detailed_subject
    from imavatar.eval.evaluate import evaluate
    from imavatar.eval.template import evaluate_template
    from imavatar.morphable.volume import VolumeSubject
    from imavatar.train.model_io import load_trained_avatar, resolve_device

    if args.ceiling_layers and not args.ceiling:
        raise ImavatarError("--ceiling-layers: add --ceiling (the layers are parts of the ceiling's subject)")
    if is_head(args.checkpoint):
        if args.ceiling:
            raise ImavatarError(f"--ceiling: {args.checkpoint} is a head; the ceiling is of a trained checkpoint's grids")
        if args.floor:
            raise ImavatarError(f"--floor: {args.checkpoint} is a head, the floor itself; pass a checkpoint to score "
                                f"beside it")
        return report(args, evaluate_head(args))

    trained = load_trained_avatar(args.checkpoint, trust=args.trust_checkpoint, device=resolve_device(args.device))
    # built once: a volume subject (seconds to mesh) only when the ceiling asks for it
    surface = detailed_subject(open_split(args.data, args.split), ("full", "volume") if args.ceiling else ("full",))
    subject = None if isinstance(surface, VolumeSubject) else surface  # the detail fit's: a head with height layers
    if args.ceiling and surface is None:
        raise ImavatarError(f"{args.data}: --ceiling needs a synthetic dataset rendered with --detail full or volume "
                            f"(its {args.split} split records no detailed subject)")
    if args.ceiling_layers and subject is None:
        raise ImavatarError(f"{args.data}: --ceiling-layers needs --detail full data (a volume subject's hair and "
                            f"torso are not layers of its head)")
    ceiling = with_subject_surface(trained, surface) if args.ceiling else None  # refuses before the evaluation
    res = args.res or int(trained.config["resolution"])

    def scores(avatar, image_dir=None) -> dict:
        return evaluate(avatar, args.data, args.split, res, args.tracer, args.mesh_res, max_frames=args.max_frames,
                        image_dir=image_dir, progress=not args.quiet)

    def headline(m: dict) -> dict:
        return {"face_psnr": m["face"]["psnr"], "face_ssim": m["face"]["ssim"], "normal_error_deg": m["normal_error_deg"],
                "silhouette_iou": m["silhouette_iou"], "mask_psnr": m["mask"]["psnr"], "chamfer": m["chamfer"]}

    metrics = scores(trained, args.images)
    if subject is not None:
        metrics["detail_fit"] = detail_fit(trained.avatar, subject)
    if ceiling is not None:
        metrics["ceiling"] = headline(scores(ceiling))
    if args.ceiling_layers:
        partial = layer_ceilings(trained, subject, ("identity", "relief+hair", "none"))
        metrics["ceiling_layers"] = {name: headline(scores(avatar)) for name, avatar in partial.items()}
    if args.floor:  # the head the checkpoint records, at the avatar's resolution on the avatar's frames
        metrics["floor"] = evaluate_template(trained.avatar.head.spec, args.data, args.split, res,
                                             max_frames=args.max_frames, progress=not args.quiet)
    return report(args, metrics)


def report(args, metrics: dict) -> int:
    """Write the metrics JSON and markdown, print the headline numbers."""
    from pathlib import Path

    from imavatar.eval.report import format_value, text_table, write_markdown, write_metrics_json

    out = Path(args.out)
    write_metrics_json(out, metrics)
    write_markdown(out.with_suffix(".md"), metrics_markdown(metrics, f"{args.checkpoint} on {args.data}/{args.split}"))
    f = metrics["face"]
    print(f"{metrics['frames']} frames: face PSNR {format_value(f['psnr'])} dB, SSIM {format_value(f['ssim'])}, "
          f"normal error {format_value(metrics['normal_error_deg'])} deg, keypoints "
          f"{format_value(metrics['keypoint_error_px'])} px -> {out}")
    if metrics.get("keypoint_note"):
        print(f"note: {metrics['keypoint_note']}")
    if metrics.get("floor"):  # one table of every figure replaces the lines below
        print("beside the template-only floor (the head posed with the data's parameters):")
        print(text_table(figure_rows(metrics, metrics["floor"])), end="")
        print(VERSUS_NOTE)
    else:
        m = metrics["mask"]
        print(f"mask PSNR {format_value(m['psnr'])} dB, SSIM {format_value(m['ssim'])}, silhouette IoU "
              f"{format_value(metrics['silhouette_iou'])}, chamfer {format_value(metrics['chamfer'])}")
        shown = {name: c for name, c in metrics["classes"].items() if c["frames"]}
        if shown:
            print("by class: " + "; ".join(f"{name} PSNR {format_value(c['psnr'])} dB, normal error "
                                           f"{format_value(c['normal_error_deg'])} deg ({c['frames']} frames)"
                                           for name, c in shown.items()))
    fit = metrics.get("detail_fit")
    if fit:
        start = fit.get("template_start", {}).get("identity")
        start_normal = fit.get("template_start", {}).get("normal_error_deg")
        print(f"subject's identity offsets ({fit['truth_rms_mm']:.2f} mm rms): learned with rms error "
              f"{fit['identity']['rms_error_mm']:.2f} mm, correlation {fit['identity']['correlation']:.2f}"
              + (f" (template start {start['rms_error_mm']:.2f} mm, {start['correlation']:.2f})" if start else "")
              + f"; canonical normal error {fit['normal_error_deg']:.2f} deg"
              + (f" (template start {start_normal:.2f})" if start_normal is not None else ""))
    if metrics.get("ceiling"):
        c = metrics["ceiling"]
        print(f"ceiling (the subject's surface on the avatar's grids): face PSNR {format_value(c['face_psnr'])} dB, "
              f"normal error {format_value(c['normal_error_deg'])} deg, silhouette IoU "
              f"{format_value(c.get('silhouette_iou'))}, mask PSNR {format_value(c.get('mask_psnr'))} dB, chamfer "
              f"{format_value(c.get('chamfer'))}")
    for name, c in (metrics.get("ceiling_layers") or {}).items():
        which = "none of the subject's layers (its base head)" if name == "none" else f"the subject's {name} only"
        print(f"ceiling with {which}: face PSNR {format_value(c['face_psnr'])} dB, "
              f"normal error {format_value(c['normal_error_deg'])} deg")
    return 0

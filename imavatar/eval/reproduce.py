"""The paper's synthetic experiment (Table 1, Fig. 3, Fig. 4) over a grid of subjects x methods.

Layout under OUT: data/<subject>/ (synthesised), runs/<subject>/<method>/ (ckpt.pt and, when
finished, metrics.json), then table.md, table.json, fig4_errors.png, fig3_grid.png.
A run with metrics.json is skipped; one with only a checkpoint is resumed to its budget.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..errors import ImavatarError, choice
from ..methods import METHODS
from ..morphable.detail import DETAIL_LEVELS
from ..train.config import TrainConfig

TABLE_METRICS = ("keypoint_error_px", "normal_error_deg", "l1", "psnr", "ssim", "lpips")
PLOT_METRICS = ("keypoint_error_px", "normal_error_deg")
PLOT_SCALARS = ("expression_norm", "jaw_magnitude")


@dataclass
class ReproduceConfig:
    subjects: list
    methods: tuple = tuple(METHODS)
    minutes: float | None = 10.0
    """training budget of every run (minutes)"""
    iters: int | None = None
    """or a step budget of every run (exactly reproducible)"""
    resolution: int = 64
    """image resolution of the synthetic subjects"""
    train_frames: int = 120
    """training frames per subject"""
    test_frames: int = 30
    """test frames per subject"""
    eval_frames: int | None = None
    """evaluate at most this many test frames"""
    eval_mesh_resolution: int = 128
    """marching-cubes grid of the chamfer meshes"""
    grid_columns: int = 4
    """methods per row of the Fig. 3 grid"""
    device: str = "cpu"
    train: TrainConfig = field(default_factory=TrainConfig)
    """every run's training settings (its method and resolution are the run's)"""
    detail: str = choice("full", DETAIL_LEVELS)
    """the synthetic subjects' geometry beyond the morphable head (see imavatar synth)"""


def parse_subjects(text: str) -> list:
    """'builtin:0..K' (inclusive) or a comma list of subjects -> ['builtin:0', ...]"""
    out = []
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        if part.startswith("builtin:") and ".." in part:
            lo, _, hi = part[len("builtin:"):].partition("..")
            if not (lo.isdigit() and hi.isdigit()) or int(hi) < int(lo):
                raise ImavatarError(f"--subjects: expected builtin:A..B with A <= B, got '{part}'")
            out += [f"builtin:{k}" for k in range(int(lo), int(hi) + 1)]
        else:
            out.append(part)
    if not out:
        raise ImavatarError("--subjects: no subject given (e.g. builtin:0..2)")
    return out


def slug(subject: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in subject)


def ensure_subject_data(out: Path, subject: str, cfg: ReproduceConfig) -> Path:
    from ..data.synth import SynthConfig, generate
    from ..morphable.subject import resolve_subject

    data = out / "data" / slug(subject)
    if not (data / "test").is_dir() or not (data / "train").is_dir():
        generate(data, resolve_subject(subject), SynthConfig(resolution=cfg.resolution, train_frames=cfg.train_frames,
                                                             test_frames=cfg.test_frames, detail=cfg.detail),
                 overwrite=True,
                 progress=False)
    return data


def run_one(data: Path, run_dir: Path, subject: str, method: str, cfg: ReproduceConfig) -> dict:
    """Train (or resume) one run to its budget, evaluate on the test split, write metrics.json."""
    from .evaluate import evaluate
    from .report import to_jsonable
    from ..train.model_io import load_trained_avatar
    from ..train.trainer import CKPT_NAME, Trainer

    done = run_dir / "metrics.json"
    if done.is_file():
        return json.loads(done.read_text())
    resume = (run_dir / CKPT_NAME).is_file()
    tc = replace(cfg.train, method=method, resolution=cfg.resolution)
    trainer = Trainer(data, run_dir, None if resume else tc, subject=subject, device=cfg.device, resume=resume,
                      progress=False)
    minutes = None if cfg.minutes is None else max(0.0, cfg.minutes - trainer.elapsed / 60)
    if cfg.iters is not None or minutes:
        trainer.run(iters=cfg.iters, minutes=minutes)
    trainer.close()
    trained = load_trained_avatar(run_dir / CKPT_NAME, device=cfg.device)
    res = evaluate(trained, data, "test", max_frames=cfg.eval_frames, mesh_resolution=cfg.eval_mesh_resolution,
                   progress=False)
    res.update(method=method, subject=subject, steps=trained.step, train_minutes=trainer.elapsed / 60)
    done.write_text(json.dumps(to_jsonable(res), indent=1))
    return res


def table_rows(results: dict) -> list[dict]:
    """results: {method: [per-subject evaluate() dicts]} -> one row per method, means over subjects"""
    rows = []
    for method, runs in results.items():
        row = {"method": method, "subjects": len(runs), "steps": float(np.mean([r["steps"] for r in runs]))}
        for m in TABLE_METRICS:
            vals = [r[m] if m in r else r["face"].get(m) for r in runs]
            vals = [float(v) for v in vals if v is not None]
            row[m] = float(np.mean(vals)) if vals else None
        rows.append(row)
    return rows


def pooled_bins(runs: list, scalar: str, n_bins: int = 5) -> list:
    from .binning import bin_metrics

    frames = [f for r in runs for f in r["per_frame"]]
    return bin_metrics([{m: f.get(m) for m in PLOT_METRICS} for f in frames], [f[scalar] for f in frames], n_bins)


def plot_errors(results: dict, path: Path) -> Path:
    """Fig.-4 style: each plotted metric against expression-norm and jaw-magnitude bins, one line per method."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(PLOT_METRICS), len(PLOT_SCALARS), figsize=(5 * len(PLOT_SCALARS),
                                                                             3.5 * len(PLOT_METRICS)), squeeze=False)
    for method, runs in results.items():
        for j, scalar in enumerate(PLOT_SCALARS):
            bins = pooled_bins(runs, scalar)
            centres = [(b["lo"] + b["hi"]) / 2 for b in bins]
            for i, metric in enumerate(PLOT_METRICS):
                ys = [np.nan if b["mean"].get(metric) is None else b["mean"][metric] for b in bins]
                axes[i, j].plot(centres, ys, marker="o", label=method)
                axes[i, j].set_xlabel(scalar.replace("_", " "))
                axes[i, j].set_ylabel(metric.replace("_", " "))
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


@torch.no_grad()
def image_grid(runs: dict, data: Path, path: Path, columns: int = 4, device: str = "cpu",
               resolution: int | None = None) -> Path:
    """Fig.-3 style: rows = methods (named on the left) and the ground truth, columns = the strongest
    test expression scaled 0 .. 1 (its pose and camera), colour then normals; the ground truth
    exists only for the full expression (the last column of each half)."""
    from PIL import Image, ImageDraw

    from ..data.dataset import FrameDataset
    from ..data.locate import open_split
    from ..render.renderer import render_image
    from ..methods import make_renderer
    from ..train.model_io import load_trained_avatar

    ds = FrameDataset(open_split(data, "test"), resolution=resolution, progress=False)
    strongest = max(range(len(ds)), key=lambda i: float(ds[i]["expression"].norm()))
    item = ds[strongest]
    H, W = item["mask"].shape
    scales = np.linspace(0.0, 1.0, columns)

    def normal_tile(normal, mask) -> np.ndarray:
        return np.where(mask[..., None], normal * 0.5 + 0.5, 1.0)

    rows, labels = [], []
    for method, run_dir in runs.items():
        trained = load_trained_avatar(run_dir / "ckpt.pt", device=device)
        av = trained.avatar
        renderer = make_renderer(av, "fast", trained.tracer)
        colour, normals = [], []
        for sc in scales:
            cond = av.condition(float(sc) * item["expression"][None].to(av.device), item["pose"][None].to(av.device))
            out = render_image(av, cond, item["world_mat"], item["K"], H, W, renderer=renderer)
            colour.append(out["rgb"].clamp(0, 1).cpu().numpy())
            normals.append(normal_tile(out["normal"].cpu().numpy(), out["mask"].cpu().numpy()))
        rows.append(np.concatenate(colour + normals, 1))
        labels.append(method)
    blank = np.ones((H, W, 3))
    gt_normal = (normal_tile(item["normal"].numpy(), item["normal_mask"].numpy()) if "normal" in item else blank)
    rows.append(np.concatenate([blank] * (columns - 1) + [item["image"].numpy()]
                               + [blank] * (columns - 1) + [gt_normal], 1))
    labels.append("ground truth")
    grid = (np.concatenate(rows, 0).clip(0, 1) * 255).round().astype(np.uint8)
    margin = 110  # room for the method names
    canvas = Image.new("RGB", (grid.shape[1] + margin, grid.shape[0]), "white")
    canvas.paste(Image.fromarray(grid), (margin, 0))
    draw = ImageDraw.Draw(canvas)
    for r, label in enumerate(labels):
        draw.text((6, r * H + H // 2 - 6), label, fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path


def reproduce(out: str | Path, cfg: ReproduceConfig, progress: bool = True) -> dict:
    """Run the whole grid (resumable) and write the table, plot and image grid. -> paths and rows"""
    from .report import markdown_table, to_jsonable, write_markdown

    out = Path(out)
    unknown = [m for m in cfg.methods if m not in METHODS]
    if unknown:
        raise ImavatarError(f"--methods: unknown method(s) {unknown}, expected some of {list(METHODS)}")
    if cfg.minutes is None and cfg.iters is None:
        raise ImavatarError("reproduce: give --minutes-per-run or --iters-per-run")
    grid = [(s, m) for s in cfg.subjects for m in cfg.methods]
    results: dict = {m: [] for m in cfg.methods}
    bar = tqdm(grid, desc="reproduce", unit="run", disable=not progress)
    for subject, method in bar:
        bar.set_postfix(subject=subject, method=method)
        data = ensure_subject_data(out, subject, cfg)
        results[method].append(run_one(data, out / "runs" / slug(subject) / method, subject, method, cfg))
    bar.close()
    rows = table_rows(results)
    columns = ["method", "subjects", "steps", *TABLE_METRICS]
    note = ("Mean over subjects of the test (extrapolation) split; image metrics on the face interior. "
            "keypoint error in pixels, normal error in degrees.\n\n")
    undefined = sorted({m for m, runs in results.items() for r in runs if r.get("keypoint_note")})
    if undefined:
        note += f"Keypoint error is not defined for {', '.join(undefined)} (no landmark correspondence).\n\n"
    write_markdown(out / "table.md", note + markdown_table(rows, columns))
    (out / "table.json").write_text(json.dumps(to_jsonable({"rows": rows, "subjects": cfg.subjects}), indent=1))
    plot = plot_errors(results, out / "fig4_errors.png")
    first = cfg.subjects[0]
    grid_png = image_grid({m: out / "runs" / slug(first) / m for m in cfg.methods}, out / "data" / slug(first),
                          out / "fig3_grid.png", cfg.grid_columns, cfg.device, cfg.resolution)
    return {"rows": rows, "table": out / "table.md", "json": out / "table.json", "plot": plot, "grid": grid_png}

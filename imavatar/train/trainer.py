"""The training loop: one pixel's path is data -> rays -> search/trace -> shading -> loss.

    trainer = Trainer(data_dir, run_dir, TrainConfig(), device="cpu")
    trainer.run(iters=2000)          # or minutes=10; Ctrl-C saves and exits cleanly

Every step draws its frame and rays from a generator seeded by (seed, step), and
the checkpoint holds everything that evolves (weights, Adam, per-frame codes, the
fast path's coarse mesh), so a resumed run ends where an uninterrupted one would.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..data.dataset import FrameDataset
from ..data.format import JSON_NAME
from ..data.locate import open_split, subject_of
from ..data.ray_sampling import RayBatch, sample_rays
from ..errors import ImavatarError
from ..fields.presets import FieldsConfig, preset
from ..morphable.flame import load_flame
from ..morphable.spec import HeadSpec
from ..morphable.subject import DEFAULT_SUBJECT, resolve_subject
from ..render.false_hits import behind_hit_sdf
from ..render.rays import Rays
from ..models import losses as L
from .checkpoint import keep_periodic_copy, load_checkpoint, save_checkpoint
from .config import TrainConfig
from .distributed import DistContext
from .frame_codes import FrameCodes
from .guard import DivergenceGuard
from .logger import ScalarLogger
from ..methods import METHODS, build_avatar, make_renderer
from .pseudo_gt import NearestVertexLookup, class_targets
from ..data import semantics as sem
from ..data.camera import frustum_radius, intrinsics_matrix
from .template_init import initialise_from_template, parameter_groups
from ..morphable.template_surface import TemplateSurface
from .error_tiles import ErrorTiles, ray_errors
from .validation import save_validation_image

CKPT_NAME = "ckpt.pt"
NAN_HOOK = "IMAVATAR_TEST_NAN_STEPS"  # test hook: comma-separated steps whose loss is made NaN


def training_subject(split, subject: str | None, flame: str | None) -> tuple[HeadSpec, str]:
    """The morphable head behind a dataset: explicit flags, else what the dataset records."""
    recorded = subject_of(split)
    if flame is None and subject is None and recorded is not None and recorded.startswith("flame:"):
        flame = recorded[len("flame:"):]  # tracked with the user's FLAME: train on the same, shaped head
        if not Path(flame).is_file():
            raise ImavatarError(f"{split.sequences[0].root}: the dataset was tracked with the FLAME model {flame}, "
                                f"which is not there; pass --flame PATH")
    if flame is not None:
        return load_flame(flame, shape_params=split.sequences[0].shape_params), f"flame:{flame}"
    subject = subject or recorded or DEFAULT_SUBJECT
    return resolve_subject(subject, shape_params=split.sequences[0].shape_params), subject


class Trainer:
    def __init__(self, data_dir: str | Path, run_dir: str | Path, cfg: TrainConfig | None = None,
                 subject: str | None = None, flame: str | None = None, device="cpu", resume: bool = False,
                 progress: bool = True, trust_checkpoint: bool = False):
        self.run_dir = Path(run_dir)
        self.trust_checkpoint = trust_checkpoint  # --resume of a checkpoint that needs the full unpickler
        self.ckpt_path = self.run_dir / CKPT_NAME
        self.device = torch.device(device)
        self.dist = DistContext.from_env(self.device)
        self.progress = progress and self.dist.is_main
        self._val_item, self.val_psnr = None, float("nan")  # validation frame (loaded on first use), its PSNR
        self.error_tiles = ErrorTiles()  # where the rays are still wrong (--error-sampling)
        progress = self.progress
        state = None
        if resume:
            if not self.ckpt_path.is_file():
                raise ImavatarError(f"--resume: no checkpoint at {self.ckpt_path}")
            state = load_checkpoint(self.ckpt_path, trust=trust_checkpoint)
            cfg = TrainConfig.from_dict(state["config"])
            subject = state.get("subject", subject)
        elif self.ckpt_path.exists():
            raise ImavatarError(f"{self.ckpt_path} exists: pass --resume to continue it or choose another --out")
        self.cfg = cfg = cfg or TrainConfig()
        cfg.validate()
        torch.manual_seed(cfg.seed)

        split = open_split(data_dir, "train")
        self.data_dir = str(data_dir)
        self.dataset = FrameDataset(split, resolution=cfg.resolution or None, load_extras=False, progress=progress)
        if cfg.resolution == 0:  # the dataset's own; recorded so eval and resumes render at the same size
            self.cfg = cfg = replace(cfg, resolution=int(self.dataset.output_size(0)[0]))
        if state is None and cfg.fit_bounds:  # recorded in the config: a resume keeps the sphere
            radius = self._visible_radius(split)
            if radius > cfg.tracing.bounding_radius:
                self.cfg = cfg = replace(cfg, tracing=replace(cfg.tracing, bounding_radius=round(radius, 3)))
        if state is not None and "head" in state:
            self.spec, self.subject = HeadSpec.from_arrays(state["head"], str(self.ckpt_path)), subject
        else:
            self.spec, self.subject = training_subject(split, subject, flame)
        if state is not None and "fields" in state:  # the architecture the run was trained with
            fields = FieldsConfig.from_dict(state["fields"], str(self.ckpt_path))
        else:
            fields = preset(cfg.preset, cfg.latent_dim)
            if cfg.init == "template" and cfg.deformation_init == "prior":
                fields.deformation.template_prior = cfg.template_prior_resolution
                fields.deformation.prior_sampling = cfg.template_prior_sampling
            if cfg.init == "template" and cfg.geometry_init == "prior":
                fields.geometry.template_sdf = cfg.template_sdf_resolution
                fields.geometry.template_sdf_parts = cfg.template_sdf_parts
                fields.geometry.template_sdf_smooth = cfg.template_sdf_smooth
                fields.geometry.template_sdf_gradient = cfg.template_sdf_gradient
                fields.geometry.template_sdf_face = cfg.template_sdf_face if cfg.template_sdf_parts else 0.0
                fields.geometry.residual_scale = cfg.sdf_residual_scale
                fields.geometry.residual_on_parts = cfg.sdf_residual_on_parts or not cfg.template_sdf_parts
                fields.geometry.softplus_beta = cfg.sdf_residual_beta
        self.avatar = build_avatar(self.spec, cfg.preset, device=self.device, method=cfg.method, fields=fields)
        self.avatar.bounding_radius = cfg.tracing.bounding_radius  # meshes are extracted where it is traced
        # methods that always carry a per-frame code (NerFACE) say how long it is
        latent_dim = getattr(self.avatar, "frame_latent_dim", fields.geometry.latent_dim)
        self.codes = FrameCodes(len(self.dataset), latent_dim, cfg.refine_pose).to(self.device)
        self.renderer = make_renderer(self.avatar, cfg.tracer, cfg.tracing)
        groups = parameter_groups(self.avatar, cfg.table_lr_factor, cfg.shading_lr_factor, cfg.geometry_lr_factor)
        groups[0]["params"] += [p for p in self.codes.parameters() if p.requires_grad]  # one group as before
        self.optimizer = torch.optim.Adam(groups, lr=cfg.lr)
        self.pseudo_gt = NearestVertexLookup.from_head(self.avatar.head, cfg.flame_max_distance)
        self.surface_method = getattr(self.avatar, "training_losses", None) is None  # volumetric ones have no sdf
        self.template = (TemplateSurface.from_head(self.avatar.head)
                         if self.uses_flame_distance or self.uses_clearance or (state is None and cfg.init == "template")
                         else None)
        if state is None and cfg.init == "template" and self.surface_method:
            self._initialise_from_template()
        self.guard = DivergenceGuard()
        self.step = 0
        self.lr_scale = 1.0
        self.elapsed = 0.0
        frames = [seq.frames[f] for seq, f in (split.frame(i) for i in range(len(split)))]
        self.train_params = {"expression": np.stack([f.expression for f in frames]).astype(np.float32),
                             "pose": np.stack([f.pose for f in frames]).astype(np.float32)}
        self.intrinsics = np.asarray(split.sequences[0].intrinsics, np.float32)  # the training camera
        if state is not None:
            self._load_state(state)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.logger = ScalarLogger(self.run_dir, resume_step=self.step if resume else None) if self.dist.is_main else None
        self._fresh = state is None
        self.dist.barrier()  # every rank has checked the run folder before rank 0 writes into it
        nan_steps = os.environ.get(NAN_HOOK, "")
        self._nan_steps = {int(s) for s in nan_steps.split(",") if s.strip()}

    @property
    def uses_flame_loss(self) -> bool:
        return self.cfg.flame_weight > 0 and METHODS[self.cfg.method].flame_supervision

    @property
    def uses_flame_distance(self) -> bool:
        return self.cfg.flame_distance_weight > 0 and METHODS[self.cfg.method].flame_supervision

    @property
    def uses_clearance(self) -> bool:
        return self.cfg.semantic_priors and self.cfg.hair_clearance_weight > 0 and self.has_semantics

    @property
    def _weighs_beyond(self) -> bool:
        """whether hair, clothing and other rays take a mask weight of their own (--mask-weight-beyond)"""
        return self.cfg.mask_weight_beyond is not None and self.cfg.mask_weight_beyond != self.cfg.mask_weight

    @property
    def _weighs_band(self) -> bool:
        """whether background rays beside hair and clothing, or in the mask's concavities, take it too
        (--mask-beyond-band, --mask-gap)"""
        cfg = self.cfg
        return (cfg.semantic_priors and (cfg.mask_beyond_band > 0 or cfg.mask_gap > 0) and self._weighs_beyond
                and self.has_semantics)

    @property
    def has_semantics(self) -> bool:
        return any(sem.FOLDER in extras for extras in self.dataset.extras)

    def _visible_radius(self, split) -> float:
        """frustum_radius of the training cameras, 5 % spare (data/camera.py)."""
        seq = split.sequences[0]
        H, W = self.dataset.output_size(0)
        mats = torch.tensor(np.stack([seq.frames[f].world_mat for s, f in split.items if s == 0]), dtype=torch.float64)
        K = intrinsics_matrix(torch.tensor(np.asarray(seq.intrinsics), dtype=torch.float64), (H, W))
        return 1.05 * frustum_radius(mats, K, H, W, self.cfg.tracing.bounding_center)

    def _initialise_from_template(self) -> None:
        """Fresh runs only (a resume loads the trained weights instead); the coarse mesh of the fast
        path is built after it, from the fitted sdf."""
        cfg = self.cfg
        report = initialise_from_template(self.avatar, cfg.init_geometry_steps, cfg.init_deformation_steps, cfg.seed,
                                          self.renderer.config.bounding_radius, self.template)
        self.renderer.refresh_mesh()
        geo, deform = report["geometry"], report["deformation"]
        if self.progress:
            how = "fitted" if geo["loss"] is not None else "baked into a grid"
            tqdm.write(f"template init: sdf {how} in {geo['seconds']:.1f} s (normal error "
                       f"{geo['normal_error_deg']:.1f} deg)" + (f", deformation field distilled in "
                                                                f"{deform['seconds']:.1f} s" if deform else ""))

    def trainable_parameters(self) -> list:
        return [p for p in list(self.avatar.parameters()) + list(self.codes.parameters()) if p.requires_grad]

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {
            "model": self.avatar.state_dict(), "optimizer": self.optimizer.state_dict(),
            "codes": self.codes.state_dict(), "step": self.step, "config": self.cfg.to_dict(),
            "fields": self.avatar.config.to_dict(), "tracer": self.renderer.config.to_dict(),
            "head": self.spec.to_arrays(), "subject": self.subject, "data": self.data_dir,
            "train_params": self.train_params, "intrinsics": self.intrinsics, "fast_path": self.renderer.fast_state(),
            "guard": self.guard.state_dict(),
            "lr_scale": self.lr_scale, "elapsed": self.elapsed, "method": self.cfg.method,
            "error_tiles": self.error_tiles.state_dict(),
        }

    def _load_state(self, state: dict) -> None:
        try:
            self.avatar.load_state_dict(state["model"])
            self.codes.load_state_dict(state["codes"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise ImavatarError(f"{self.ckpt_path}: checkpoint does not match this dataset/model "
                                f"({str(err).splitlines()[0]})") from None
        self.step = int(state["step"])
        self.renderer.load_fast_state(state.get("fast_path", {}))
        self.guard.load_state_dict(state.get("guard", {}))
        self.lr_scale = float(state.get("lr_scale", 1.0))
        self.elapsed = float(state.get("elapsed", 0.0))
        self.error_tiles.load_state_dict(state.get("error_tiles", {}))

    def save(self) -> None:
        """Rank 0 writes (atomically); the others wait so nobody reads a file being replaced."""
        if self.dist.is_main:
            save_checkpoint(self.ckpt_path, self.state_dict())
        self.dist.barrier()

    def rollback(self) -> None:
        """Back to the last checkpoint with half the learning rate."""
        state = load_checkpoint(self.ckpt_path, trust=self.trust_checkpoint)
        step, guard, lr_scale = self.step, self.guard.state_dict(), self.lr_scale
        self._load_state(state)
        self.step = step  # keep drawing new batches instead of replaying the failing ones
        self.guard.load_state_dict(guard)
        self.lr_scale = lr_scale * self.guard.lr_factor
        self.guard.rolled_back()
        tqdm.write(f"step {step}: {self.guard.max_consecutive} non-finite steps in a row; rolled back to the "
                   f"last checkpoint, learning rate x{self.lr_scale:g}")

    # ------------------------------------------------------------------ one step
    def learning_rate(self) -> float:
        warmup = min(1.0, (self.step + 1) / self.cfg.lr_warmup) if self.cfg.lr_warmup else 1.0
        return self.cfg.lr * self.lr_scale * warmup * 0.5 ** (self.step / self.cfg.lr_half_life)

    def _set_geometry_progress(self) -> None:
        """Coarse-to-fine of hash-grid geometries started from a sphere; all levels otherwise."""
        geometry = getattr(self.avatar, "geometry", None)
        if hasattr(geometry, "set_progress"):
            ramp = self.cfg.init == "sphere" and self.cfg.coarse_to_fine > 0
            geometry.set_progress(min(1.0, self.step / self.cfg.coarse_to_fine) if ramp else 1.0)

    def _batch(self, generator: torch.Generator):
        idx = int(torch.randint(len(self.dataset), (1,), generator=generator))
        item = self.dataset[idx]
        weighted = round(self.cfg.rays * self.cfg.error_sampling)
        weights = self.error_tiles.weights() if weighted else None
        H, W = item["mask"].shape
        rb = sample_rays(item, self.cfg.rays, generator, weights, weighted, round(self.cfg.rays * self.cfg.edge_rays),
                         max(1, round(self.cfg.edge_radius * max(H, W))))
        if self._weighs_band and "semantic" in item:
            band = sem.beyond_band(item["semantic"].numpy(), round(self.cfg.mask_beyond_band * max(H, W)))
            if self.cfg.mask_gap > 0:
                band |= sem.mask_concavities(item["mask"].numpy(), round(self.cfg.mask_gap * max(H, W)))
            rb.extras["beyond_band"] = torch.from_numpy(band.reshape(-1))[rb.pixel_index]
        rb = _slice_rays(rb, self.dist.shard(self.cfg.rays))
        dev = self.device
        pose, world_mat, latent = self.codes.apply(torch.tensor([idx], device=dev), item["pose"][None].to(dev),
                                                   item["world_mat"][None].to(dev))
        cond = self.avatar.condition(item["expression"][None].to(dev), pose, latent)
        rays = Rays.from_pixels(rb.uv[None].to(dev), world_mat, item["K"][None].to(dev), (H, W))
        return rb, cond, rays

    def losses(self, rb, out, generator: torch.Generator, cond=None) -> dict:
        """The batch's loss terms and their total; cond (the frame's Condition) is needed by the albedo
        smoothness term only, which is skipped without it."""
        cfg, dev = self.cfg, self.device
        hit, gt_rgb, gt_mask = out.hit[0], rb.rgb.to(dev), rb.mask.to(dev)
        inside = hit & gt_mask
        own = getattr(self.avatar, "training_losses", None)  # volumetric methods bring their own objective
        if own is not None:
            terms = own(out, gt_rgb, gt_mask, cfg)
            total = terms.pop("total") * hit.shape[0] / cfg.rays  # this rank's share of the batch
        else:
            semantic = rb.extras.get("semantic") if self.cfg.semantic_priors else None
            band = rb.extras.get("beyond_band") if semantic is not None else None
            terms, total = self._surface_losses(out, gt_rgb, gt_mask, generator, cond,
                                                None if semantic is None else semantic.to(dev),
                                                None if band is None else band.to(dev))
        if self.step in self._nan_steps:
            total = total * float("nan")
        terms["total"] = total
        with torch.no_grad():
            terms["psnr"] = L.psnr(out.rgb[0][inside], gt_rgb[inside]) if inside.any() else torch.tensor(0.0)
            terms["hit_iou"] = (hit & gt_mask).sum() / (hit | gt_mask).sum().clamp_min(1)
        return terms

    def _eikonal_box(self):
        """(lo [3], hi [3]) of the template sdf's box for --eikonal-region template with a template sdf
        start, else None (the tracer's bounding cube)."""
        prior = getattr(getattr(self.avatar, "geometry", None), "prior", None)
        if self.cfg.eikonal_region != "template" or prior is None:
            return None
        prior.ensure()
        return prior.lo, prior.hi

    def _surface_losses(self, out, gt_rgb, gt_mask, generator: torch.Generator, cond=None,
                        semantic: torch.Tensor | None = None,
                        band: torch.Tensor | None = None) -> tuple[dict, torch.Tensor]:
        """Eq. 11-14 (+ the authors' FLAME distance, eikonal and volume skinning-weight terms) -> terms, total.
        semantic: [N] classes of the rays' pixels (data/semantics.py) or None: the priors act by class;
        band: [N] bool, background rays that border hair or clothing or lie in the mask's concavities
        (data/semantics.py beyond_band, mask_concavities) or None."""
        cfg, dev = self.cfg, self.device
        hit = out.hit[0]
        inside = hit & gt_mask
        outside = ~inside & out.sdf_valid[0]
        alpha = L.milestone_weight(cfg.mask_alpha, cfg.mask_alpha_factor, cfg.mask_alpha_every, self.step)
        terms = {"rgb": L.rgb_loss(out.rgb[0], gt_rgb, inside),
                 "mask": L.mask_loss(out.sdf[0], gt_mask.float(), outside, alpha)}
        # per-rank losses are means over this rank's rays; rescale to the global batch
        ray_share = hit.shape[0] / cfg.rays
        total = (terms["rgb"] + cfg.mask_weight * terms["mask"]) * ray_share
        if semantic is not None and self._weighs_beyond:
            beyond = torch.isin(semantic, torch.tensor(sem.BEYOND, device=semantic.device))
            if band is not None:  # a surface where the background borders hair: pushed in as hard as hair pulls
                beyond = beyond | (band & hit)
            terms["mask_beyond"] = L.mask_loss(out.sdf[0], gt_mask.float(), outside & beyond, alpha)
            total = total + (cfg.mask_weight_beyond - cfg.mask_weight) * terms["mask_beyond"] * ray_share
        if self.uses_flame_loss and out.fields:
            gt, near = self.pseudo_gt(out.x_c[0])
            own = getattr(self.avatar, "flame_loss", None)  # baselines supervise other quantities
            if own is not None:
                terms["flame"] = own({k: v[0] for k, v in out.fields.items()}, gt, inside & near, hit.shape[0], cfg)
            else:
                pred = {k: out.fields[k][0] for k in ("E", "P", "W")}
                target, valid = class_targets(gt, near, inside, semantic)
                terms["flame"] = L.flame_loss(pred, target, valid, hit.shape[0], cfg.flame_e, cfg.flame_p,
                                              cfg.flame_w)
                if semantic is not None and cfg.rigid_w_weight > 0:
                    rigid = inside & ((semantic == sem.HAIR) | (semantic == sem.CLOTH))
                    terms["rigid_w"] = L.skinning_weight_error(pred["W"][rigid], target["W"][rigid],
                                                               cfg.rigid_w_loss).sum() / max(hit.shape[0], 1)
                    total = total + cfg.rigid_w_weight * terms["rigid_w"] * ray_share
            total = total + cfg.flame_weight * terms["flame"] * ray_share
        if self.uses_flame_distance:
            # the authors' skin pixels (class 0); without classes every hit inside the mask
            skin = inside if semantic is None else inside & ((semantic == sem.SKIN) | (semantic == sem.EYES))
            terms["flame_distance"] = L.flame_distance_loss(self.template.squared_distance(out.x_c[0][skin]),
                                                               hit.shape[0])
            weight = L.milestone_weight(cfg.flame_distance_weight, cfg.flame_distance_decay, cfg.flame_distance_every,
                                        self.step)
            total = total + weight * terms["flame_distance"] * ray_share
        if semantic is not None and self.uses_clearance:
            hair = inside & (semantic == sem.HAIR)
            terms["hair_clearance"] = L.clearance_loss(self.template.tangent_signed_distance(out.x_c[0][hair]),
                                                       cfg.hair_clearance, hit.shape[0])
            total = total + cfg.hair_clearance_weight * terms["hair_clearance"] * ray_share
        if (cfg.albedo_smoothness_weight > 0 and cond is not None
                and getattr(self.avatar.texture, "shading", None) is not None):
            x = out.x_c[0][inside].detach()  # the prior shapes the albedo, it does not move the points
            pick = torch.randperm(x.shape[0], generator=generator)[:cfg.albedo_smoothness_points].to(dev)
            if len(pick):
                x = x[pick]
                jitter = torch.randn(x.shape, generator=generator, dtype=x.dtype).to(dev) * cfg.albedo_smoothness_radius
                frame = torch.zeros(2 * len(x), dtype=torch.long, device=dev)  # a batch is one frame
                a = self.avatar.albedo_points(torch.cat([x, x + jitter]), frame, cond)
                terms["albedo_smoothness"] = L.albedo_smoothness_loss(*a.chunk(2))
                total = total + cfg.albedo_smoothness_weight * terms["albedo_smoothness"] * ray_share
        if cfg.eikonal_weight > 0:
            u = torch.rand(cfg.eikonal_points, 3, generator=generator).to(dev)
            box = self._eikonal_box()
            if box is None:
                pts = (u * 2 - 1) * self.renderer.config.bounding_radius
            else:
                lo, hi = (t.to(u) for t in box)
                pts = lo + (hi - lo) * u
            pts = pts[self.dist.shard(cfg.eikonal_points)]
            _, _, grad = self.avatar.sdf_gradient(pts, create_graph=True)
            point_share = pts.shape[0] / cfg.eikonal_points
            terms["eikonal"] = L.eikonal_loss(grad)
            total = total + cfg.eikonal_weight * terms["eikonal"] * point_share
            fields = self.avatar.deformer.point_fields(pts) if self.uses_flame_loss and cfg.volume_w_weight > 0 else {}
            if "W" in fields:  # deformers with canonical skinning weights
                gt, _ = self.pseudo_gt(pts)
                terms["volume_w"] = ((fields["W"] - gt["W"]) ** 2).sum(-1).mean()
                total = total + cfg.volume_w_weight * terms["volume_w"] * point_share
        return terms, total

    def _false_hits(self, out, rays, cond, rb):
        """--mask-false-hits behind: the hits where the mask says background take the mask term's point inside
        the surface behind them (render/false_hits.py); the surface terms keep the hit itself."""
        if self.cfg.mask_false_hits != "behind" or not self.surface_method:
            return out
        rows = (out.hit[0] & ~rb.mask.to(self.device)).nonzero()[:, 0]
        if rows.numel() == 0:
            return out
        tc = self.renderer.config
        new = behind_hit_sdf(self.avatar, cond, rays, out.depth.reshape(-1), out.x_c.reshape(-1, 3),
                             out.x_d.reshape(-1, 3), rows, tc.local_window, tc.local_samples)
        sdf = out.sdf.reshape(-1).index_put((rows,), new.to(out.sdf.dtype)).reshape(out.sdf.shape)
        return replace(out, sdf=sdf)

    def train_step(self) -> dict:
        generator = torch.Generator().manual_seed(self.cfg.seed * 1_000_003 + self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = self.learning_rate() * group.get("lr_factor", 1.0)
        self._set_geometry_progress()
        rb, cond, rays = self._batch(generator)
        out = self._false_hits(self.renderer(rays, cond), rays, cond, rb)
        # ranks see different rays: refresh the coarse mesh early only together
        self.renderer.mesh_stale = not self.dist.all_true(not self.renderer.mesh_stale)
        terms = self.losses(rb, out, generator, cond)
        if self.cfg.error_sampling > 0:  # this rank's rays only: each rank's map follows what it sees
            H, W = rays.image_size
            self.error_tiles.update(rb.pixel_index, ray_errors(out.rgb[0], rb.rgb.to(self.device), out.hit[0],
                                                               rb.mask.to(self.device)), H, W)
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        params = self.trainable_parameters()
        self.dist.all_reduce_grads(params)
        if self.guard.check(terms["total"], params, agree=self.dist.all_true):
            # the norm before clipping is logged either way: spikes are how divergence announces itself
            terms["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, self.cfg.grad_clip or float("inf"))
            self.optimizer.step()
            terms["skipped"] = 0
        else:
            terms["skipped"] = 1
            tqdm.write(f"step {self.step}: non-finite loss or gradient, step skipped")
        self.step += 1
        if self.guard.needs_rollback:
            self.rollback()
        return {k: float(v.detach()) if torch.is_tensor(v) else float(v) for k, v in terms.items()}

    # ------------------------------------------------------------------ loop
    def run(self, iters: int | None = None, minutes: float | None = None) -> dict:
        """Train until `iters` total steps or `minutes` of this run; returns the last scalars."""
        if iters is None and minutes is None:
            raise ImavatarError("train: give --iters or --minutes")
        cfg = self.cfg
        if self._fresh:
            self.save()  # a valid checkpoint exists from the start (resume and roll-back target)
            self._fresh = False
        start = time.perf_counter()
        base_elapsed = self.elapsed
        bar = tqdm(total=iters, initial=self.step, disable=not self.progress, desc="train", unit="step")
        scalars: dict = {}
        try:
            while True:
                if iters is not None and self.step >= iters:
                    break
                if minutes is not None and time.perf_counter() - start >= minutes * 60:
                    break
                t0 = time.perf_counter()
                scalars = self.train_step()
                scalars["step_s"] = time.perf_counter() - t0
                scalars["lr"] = self.learning_rate()
                self.elapsed = base_elapsed + time.perf_counter() - start
                if self.step % cfg.val_every == 0:
                    self.validate()
                    scalars["val_psnr"] = self.val_psnr
                if self.logger is not None:
                    self.logger.log(self.step, scalars)
                bar.update(1)
                bar.set_postfix(loss=f"{scalars['total']:.4f}", psnr=f"{scalars['psnr']:.1f}",
                                val=f"{self.val_psnr:.1f}" if math.isfinite(self.val_psnr) else "-",
                                iou=f"{scalars['hit_iou']:.2f}", s_step=f"{scalars['step_s']:.2f}")
                if self.step % cfg.ckpt_every == 0:
                    self.save()
                    if self.dist.is_main:
                        keep_periodic_copy(self.ckpt_path, self.step, keep=cfg.keep_checkpoints)
        except KeyboardInterrupt:
            tqdm.write(f"interrupted at step {self.step}: saving {self.ckpt_path}")
            self.save()
            bar.close()
            self.close()
            raise
        bar.close()
        self.save()
        self.validate()
        scalars["val_psnr"] = self.val_psnr
        if self.logger is not None:
            self.logger.flush()  # run() may be called again (e.g. train, evaluate, train on)
        return scalars

    def close(self) -> None:
        """Release the log files (the trainer can still be saved, not run)."""
        if self.logger is not None:
            self.logger.close()
            self.logger = None

    def validate(self) -> Path | None:
        """Prediction | normals | GT of the validation frame (`_validation_frame`) as RUN/val/step_<step>.png
        (rank 0); its PSNR over the mask goes to the progress bar and the scalar log as val_psnr."""
        if not self.dist.is_main:
            return None
        item, held_out = self._validation_frame()
        expression, pose = item["expression"][None].to(self.device), item["pose"][None].to(self.device)
        world_mat = item["world_mat"][None].to(self.device)
        if held_out:  # a frame training never saw has no per-frame codes: evaluation's condition
            cond = self.avatar.condition(expression, pose)
        else:
            idx = torch.tensor([0], device=self.device)
            pose, world_mat, latent = self.codes.apply(idx, pose, world_mat)
            cond = self.avatar.condition(expression, pose, latent)
        path = self.run_dir / "val" / f"step_{self.step:07d}.png"
        self.val_psnr = save_validation_image(self.avatar, self.renderer, cond, world_mat[0], item, path)
        return path

    def _validation_frame(self) -> tuple[dict, bool]:
        """The middle frame of the dataset's test split at the training resolution (held out, so its PSNR
        says how the avatar generalises), or the first training frame when the data has no test split."""
        if self._val_item is None:
            self._val_item = (self.dataset[0], False)
            if (Path(self.data_dir) / "test" / JSON_NAME).is_file():  # not a lone sequence folder
                try:
                    test = FrameDataset(open_split(self.data_dir, "test"), resolution=self.cfg.resolution,
                                        cache=False, load_extras=False, load_semantic=False)
                    self._val_item = (test[len(test) // 2], True)
                except ImavatarError as err:  # a broken test split must not stop training
                    tqdm.write(f"validation on the first training frame: {err}")
        return self._val_item


def _slice_rays(rb: RayBatch, part: slice) -> RayBatch:
    """The rays of this rank (all of them in a single process)."""
    if part == slice(0, len(rb)):
        return rb
    return RayBatch(rb.pixel_index[part], rb.uv[part], rb.rgb[part], rb.mask[part], rb.origins[part],
                    rb.directions[part], {k: v[part] for k, v in rb.extras.items()})

"""Template initialisation: start training from the morphable head instead of a sphere.

    surface = TemplateSurface.from_head(avatar.head)
    fit_geometry(avatar, surface, steps=300, generator=g)       # sdf -> the canonical template
    distill_deformation(avatar.deformer.field, avatar.head, surface, steps=200, generator=g)

The photometric loss only reaches the geometry through the traced surface, and from a
sphere it settles on a smooth blob within a CPU budget; the template gives nose, lips
and brows from step 0 and leaves photometric training the detail beyond them.
"""
from __future__ import annotations

import math
import time
from contextlib import contextmanager

import torch
from torch import Tensor

from ..fields.deformation import DeformationField
from ..fields.shading import SHShading
from ..morphable.template_surface import TemplateSurface


@torch.no_grad()
def normal_error_deg(avatar, surface: TemplateSurface, n: int = 4096, seed: int = 1) -> float:
    """Mean angle (degrees) between grad sdf and the template's normals at n surface samples."""
    pts, normals, _, _ = surface.sample(n, torch.Generator().manual_seed(seed))
    _, _, grad = avatar.sdf_gradient(pts.to(avatar.device, avatar.dtype))
    cos = torch.nn.functional.cosine_similarity(grad, normals.to(grad), dim=-1).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos)).mean())


def geometry_fit_loss(avatar, surface: TemplateSurface, generator: torch.Generator, batch: int,
                      radius: float, offset_std: float) -> dict:
    """One batch of the template fit -> loss terms (scalars):
    surface (|f| at samples), normal (|grad f - n|^2 there), offset (f(p + s n) = s for
    near-surface offsets s ~ N(0, offset_std)), eikonal and far (f ~ the template's
    approximate sdf) at `batch` points uniform in the cube of half-size `radius`."""
    dev, dt = avatar.device, avatar.dtype
    pts, normals, _, _ = surface.sample(batch, generator)
    pts, normals = pts.to(dev, dt), normals.to(dev, dt)
    sdf, _, grad = avatar.sdf_gradient(pts, create_graph=True)
    s = torch.randn(batch, 1, generator=generator).to(dev, dt) * offset_std
    off = avatar.sdf_points(pts + s * normals)
    box = ((torch.rand(batch, 3, generator=generator) * 2 - 1) * radius).to(dev, dt)
    f_box, _, g_box = avatar.sdf_gradient(box, create_graph=True)
    return {"surface": sdf.abs().mean(), "normal": ((grad - normals) ** 2).sum(-1).mean(),
            "offset": (off - s[:, 0]).abs().mean(), "eikonal": ((g_box.norm(dim=-1) - 1) ** 2).mean(),
            "far": (f_box - surface.signed_distance(box)).abs().mean()}


TABLE_LR_FACTOR = 5.0  # hash-grid tables learn at 5x the MLP's rate (1e-2 against 2e-3 here)


def parameter_groups(module, table_lr_factor: float = TABLE_LR_FACTOR, shading_lr_factor: float = 1.0,
                     geometry_lr_factor: float = 1.0) -> list[dict]:
    """Adam groups of a module's trainable parameters: hash-grid tables (geometry.table_parameters)
    at `table_lr_factor` times the base rate, light coefficients (SHShading) at `shading_lr_factor`,
    the rest of a `geometry` submodule at `geometry_lr_factor`, everything else at 1x. Each group
    carries its 'lr_factor'; the caller sets lr = base * lr_factor."""
    tables = {id(p) for m in module.modules() if hasattr(m, "table_parameters") for p in m.table_parameters()}
    lights = {id(p) for m in module.modules() if isinstance(m, SHShading) for p in m.parameters()}
    geometry = getattr(module, "geometry", None)
    # at 1x the geometry stays in the base group, in the order optimiser states saved before the factor hold
    separate = isinstance(geometry, torch.nn.Module) and geometry_lr_factor != 1.0
    shape = {id(p) for p in geometry.parameters()} - tables if separate else set()
    params = [p for p in module.parameters() if p.requires_grad]
    groups = [{"params": [p for p in params if id(p) not in tables | lights | shape], "lr_factor": 1.0},
              {"params": [p for p in params if id(p) in shape], "lr_factor": float(geometry_lr_factor)},
              {"params": [p for p in params if id(p) in tables], "lr_factor": float(table_lr_factor)},
              {"params": [p for p in params if id(p) in lights], "lr_factor": float(shading_lr_factor)}]
    return [g for g in groups if g["params"]]


GEOMETRY_WEIGHTS = {"surface": 3.0, "normal": 1.0, "offset": 1.0, "eikonal": 0.1, "far": 0.3}


def fit_geometry(avatar, surface: TemplateSurface, steps: int, generator: torch.Generator, batch: int = 2048,
                 lr: float = 2e-3, radius: float = 1.2, offset_std: float = 0.02) -> dict:
    """Fit avatar.geometry's sdf to the canonical template (Adam, cosine-decayed lr).
    -> {"seconds", "normal_error_deg", "loss"}"""
    opt = torch.optim.Adam(parameter_groups(avatar.geometry), lr=lr)
    start, total = time.perf_counter(), torch.tensor(0.0)
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr * group["lr_factor"] * 0.5 * (1 + math.cos(math.pi * step / steps))
        terms = geometry_fit_loss(avatar, surface, generator, batch, radius, offset_std)
        total = sum(GEOMETRY_WEIGHTS[k] * v for k, v in terms.items())
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
    return {"seconds": time.perf_counter() - start, "normal_error_deg": normal_error_deg(avatar, surface),
            "loss": float(total.detach())}


def deformation_targets(head, surface: TemplateSurface, face: Tensor, bary: Tensor) -> dict:
    """The template's E [n, 50, 3], P [n, 36, 3], W [n, 5] interpolated at surface samples."""
    return {"E": surface.interpolate(head.expr_dirs, face, bary), "P": surface.interpolate(head.pose_dirs, face, bary),
            "W": surface.interpolate(head.weights, face, bary)}


def distill_deformation(field: DeformationField, head, surface: TemplateSurface, steps: int,
                        generator: torch.Generator, batch: int = 2048, lr: float = 1e-3,
                        offset_std: float = 0.02) -> dict:
    """Fit the deformation field's E, P, W to the template's at surface samples and near-surface
    offsets of them (which keep the surface sample's values, as the nearest-vertex pseudo-GT of
    Eq. 13 does). Each term is scaled by its targets' mean square in the batch, so all three count.
    -> {"seconds", "relative_error": {E, P, W}}"""
    dev = next(field.parameters()).device
    opt = torch.optim.Adam([p for p in field.parameters() if p.requires_grad], lr=lr)
    start = time.perf_counter()
    rel: dict = {}
    for step in range(steps):
        for group in opt.param_groups:
            group["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
        pts, normals, face, bary = surface.sample(batch, generator)
        s = torch.randn(batch, 1, generator=generator) * offset_std
        x = (pts + s * normals.to(pts)).to(dev)
        gt = deformation_targets(head, surface, face, bary)
        out = field(x)
        pred = {"E": out.E, "P": out.P, "W": out.W}
        rel = {k: ((pred[k] - gt[k].to(pred[k])) ** 2).mean() / (gt[k] ** 2).mean().clamp_min(1e-12) for k in pred}
        loss = sum(rel.values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return {"seconds": time.perf_counter() - start, "relative_error": {k: float(v.detach()) for k, v in rel.items()}}



@contextmanager
def cpu_threads(n: int):
    """Run the block with n intra-op threads. The init's small batches gain little from a second
    thread, and when another process shares the cores, OpenMP's waiting threads made the fit
    10-17x slower (15 fit steps: 1.7 s on one thread, 19-30 s on two)."""
    before = torch.get_num_threads()
    torch.set_num_threads(min(n, before))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def initialise_from_template(avatar, geometry_steps: int, deformation_steps: int, seed: int,
                             radius: float = 1.2, surface: TemplateSurface | None = None) -> dict:
    """Template start of an avatar: its sdf fitted to the canonical template and, for deformers
    with a forward E/P/W field (IMAvatar's), that field distilled from the template.
    -> {"geometry": fit_geometry's report, "deformation": distill_deformation's or None}"""
    surface = surface or TemplateSurface.from_head(avatar.head)
    generator = torch.Generator().manual_seed(seed)
    field = getattr(avatar.deformer, "field", None)
    with cpu_threads(1 if avatar.device.type == "cpu" else torch.get_num_threads()):
        # a geometry carrying the template's sdf grid is the template already: nothing to fit
        fitted = getattr(avatar.geometry, "prior", None) is None
        start = time.perf_counter()
        report = {"geometry": fit_geometry(avatar, surface, geometry_steps, generator, radius=radius) if fitted
                  else {"normal_error_deg": normal_error_deg(avatar, surface), "loss": None,
                        "seconds": time.perf_counter() - start},  # the first evaluation bakes the grid
                  "deformation": None}
        # a field carrying the template prior already deforms as the template does: nothing to distill
        if isinstance(field, DeformationField) and field.prior is None and deformation_steps > 0:
            report["deformation"] = distill_deformation(field, avatar.head, surface, deformation_steps, generator)
    return report

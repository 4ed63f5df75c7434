"""Dense reference tracer vs the mesh-seeded fast path, on this machine.

    python benchmarks/bench_tracer.py [--json out.json] [--size 128] [--rays 2048]

Scene: the `cpu` preset avatar, its geometry fitted briefly to a head-shaped sdf and
its deformer to the morphable head's skinning fields (FLAME-loss style), seen by the
default camera under a non-canonical expression and pose. Prints one table; the JSON
has the keys dense_s, fast_s, speedup, mask_agreement, search_points_per_s,
train_step_dense_s, train_step_fast_s (and a few more).
"""
from __future__ import annotations

import argparse
import json
import time

import torch
from tqdm.auto import tqdm

from imavatar.data.camera import default_world_mat
from imavatar.fields import BlobSDF
from imavatar.morphable import MorphableHead
from imavatar.models import ImplicitAvatar
from imavatar.render import Rays, Renderer, render_image
from imavatar.render.march import Marcher


def _head(k: int = 0) -> tuple[MorphableHead, str]:
    try:
        from imavatar.morphable.builtin import build_builtin_head
        return MorphableHead(build_builtin_head(k)), "built-in"
    except ImportError:
        from imavatar.deform.toy import toy_head_spec
        return MorphableHead(toy_head_spec()), "toy"


def _target_sdf() -> BlobSDF:
    """Skull, jaw, nose, cheeks, neck: a smooth union about the size of the scaled head."""
    return BlobSDF([[0, 0.05, 0], [0, -0.2, 0.1], [0, 0, 0.33], [0.2, 0.1, 0.15], [-0.2, 0.1, 0.15],
                    [0, -0.45, -0.05]], [0.32, 0.2, 0.06, 0.08, 0.08, 0.15], k=0.08)


def fit_scene(av: ImplicitAvatar, steps: int, seed: int = 0) -> None:
    """A stand-in for a trained model: sdf regression + eikonal, nearest-vertex E/P/W."""
    g = torch.Generator().manual_seed(seed)
    target = _target_sdf()
    verts = av.head.canonical_mesh().detach()
    gt = av.head.pseudo_gt()
    opt = torch.optim.Adam(list(av.geometry.parameters()) + list(av.deformer.parameters()), lr=1e-3)
    for _ in tqdm(range(steps), desc="fitting the benchmark scene", leave=False):
        x = (torch.rand(4096, 3, generator=g) * 2 - 1) * 0.9
        with torch.no_grad():
            sdf_t = target(x)[0]
        sdf, _, grad = av.sdf_gradient(x, create_graph=True)
        near = torch.cdist(x[:1024], verts).argmin(1)
        out = av.deformer.field(x[:1024])
        loss = (sdf - sdf_t).abs().mean() + 0.1 * ((grad.norm(dim=-1) - 1) ** 2).mean() \
            + 10 * (out.E - gt["E"][near]).pow(2).mean() + 10 * (out.P - gt["P"][near]).pow(2).mean() \
            + (out.W - gt["W"][near]).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def _timed(fn, repeat: int = 1):
    best, value = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - t)
    return best, value


def train_step(av: ImplicitAvatar, renderer: Renderer, rays: Rays, cond, opt) -> None:
    out = renderer(rays, cond)
    hit, valid = out.hit, out.sdf_valid & ~out.hit
    x = (torch.rand(rays.num_rays, 3) * 2 - 1) * renderer.config.bounding_radius
    _, _, grad = av.sdf_gradient(x, create_graph=True)
    logits = -50 * out.sdf[valid]
    loss = (out.rgb[hit] - 0.5).abs().mean() \
        + 2 * torch.nn.functional.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits)) \
        + 0.1 * ((grad.norm(dim=-1) - 1) ** 2).mean() + 1000 * out.fields["E"][hit].pow(2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()


def first_surface_votes(av, cond, world_mat, K, S, pixels, img_fast, img_dense) -> int:
    """How many of the given pixels the fast path got right (the nearer of the two depths
    is the first surface along a 512-sample march)."""
    rays = Rays.full_image(world_mat, K, S, S)
    o, d = (x[0, pixels] for x in (rays.origins, rays.dirs))
    z_f, z_d = img_fast["depth"].reshape(-1)[pixels], img_dense["depth"].reshape(-1)[pixels]
    cos = -(d @ world_mat[:3, :3].t())[:, 2]  # z-depth = t * cos
    t_f, t_d = z_f / cos, z_d / cos
    lo, hi = torch.minimum(t_f, t_d) - 0.05, torch.maximum(t_f, t_d) + 0.005
    n = 512
    ts = lo[:, None] + (hi - lo)[:, None] * torch.linspace(0, 1, n)
    march = Marcher(av, cond.detach(), o, d, torch.zeros(len(pixels), dtype=torch.long), 16384)
    rows = torch.arange(len(pixels)).repeat_interleave(n)
    sdf = march.eval(ts.reshape(-1), rows).sdf.reshape(-1, n)
    first = ts.gather(1, (sdf < 0).to(torch.uint8).argmax(1, keepdim=True))[:, 0]
    return int(((t_f - first).abs() < (t_d - first).abs()).sum())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write the results here")
    p.add_argument("--size", type=int, default=128, help="image size S (S x S frame)")
    p.add_argument("--rays", type=int, default=2048, help="rays per training step")
    p.add_argument("--fit-steps", type=int, default=300, help="steps fitting the stand-in trained model")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = torch's default)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    head, head_name = _head()
    av = ImplicitAvatar.from_preset(head, args.preset)
    fit_scene(av, args.fit_steps)
    expr, pose = head.zeros(1)
    expr[0, :10] = torch.linspace(1.5, -1.0, 10)
    pose[0, 3:6] = torch.tensor([0.1, 0.25, 0.0])  # neck
    pose[0, 6] = 0.3  # jaw open
    cond = av.condition(expr, pose)
    S = args.size
    world_mat = default_world_mat()
    K = torch.tensor([[-3.5 * S, 0, S / 2], [0, 3.5 * S, S / 2], [0, 0, 1.0]])

    results: dict = {"size": S, "preset": args.preset, "head": head_name, "threads": torch.get_num_threads()}
    fast = Renderer(av, "fast")
    results["mesh_refresh_s"], mesh = _timed(fast.refresh_mesh)
    results["mesh_faces"] = int(mesh.faces.shape[0])
    render_image(av, cond, world_mat, K, 16, 16, renderer=fast)  # warm-up (GL context, allocator)
    results["fast_s"], img_fast = _timed(lambda: render_image(av, cond, world_mat, K, S, S, renderer=fast), 3)
    print(f"fast render {results['fast_s']:.2f} s; now the dense reference (slow)...", flush=True)
    results["dense_s"], img_dense = _timed(lambda: render_image(av, cond, world_mat, K, S, S, method="dense"))
    results["speedup"] = results["dense_s"] / results["fast_s"]
    m_f, m_d = img_fast["mask"], img_dense["mask"]
    results["hit_fraction"] = float(m_d.float().mean())
    results["mask_agreement"] = float((m_f == m_d).float().mean())
    both = m_f & m_d
    diff = (img_fast["depth"] - img_dense["depth"]).abs()
    results["depth_max_diff"] = float(diff[both].max())
    outliers = (both & (diff > 1e-3)).reshape(-1).nonzero()[:, 0]
    results["depth_outliers"] = int(outliers.numel())
    if outliers.numel():  # which tracer found the first surface? a fine march along those rays decides
        results["outliers_fast_first"] = first_surface_votes(av, cond, world_mat, K, S, outliers, img_fast, img_dense)

    # search throughput: deformed points on the frame's rays, 3 initial guesses each, min-sdf selection
    rays = Rays.full_image(world_mat, K, S, S)
    o, d = rays.flat()
    n = min(16384, o.shape[0])
    t = 3.0 + 2.0 * torch.rand(n)  # depths across the head
    march = Marcher(av, cond.detach(), o[:n], d[:n], torch.zeros(n, dtype=torch.long), 16384)
    dt, _ = _timed(lambda: march.eval(t, torch.arange(n)), 2)
    results["search_points_per_s"] = n / dt

    # one training step (forward, backward, Adam) on random pixels
    opt = torch.optim.Adam(av.parameters(), lr=1e-5)
    uv = torch.rand(1, args.rays, 2) * S
    batch = Rays.from_pixels(uv, world_mat[None], K[None], (S, S))
    for method in ("fast", "dense"):
        r = fast if method == "fast" else Renderer(av, "dense")
        train_step(av, r, batch, av.condition(expr, pose), opt)  # warm-up
        results[f"train_step_{method}_s"], _ = _timed(
            lambda: train_step(av, r, batch, av.condition(expr, pose), opt), 2 if method == "fast" else 1)

    rows = [("frame", f"{S}x{S}, {results['hit_fraction']:.0%} of pixels on the head ({head_name} head, "
                      f"{args.preset} preset, {results['threads']} threads)"),
            ("dense render", f"{results['dense_s']:.2f} s"),
            ("fast render", f"{results['fast_s']:.3f} s  (+ {results['mesh_refresh_s']:.2f} s per mesh refresh, "
                            f"{results['mesh_faces']} faces)"),
            ("speed-up", f"{results['speedup']:.1f}x"),
            ("hit-mask agreement", f"{results['mask_agreement']:.4%}"),
            ("max depth difference", f"{results['depth_max_diff']:.2e} where both hit; "
                                     f"{results['depth_outliers']} pixel(s) above 1e-3"
                                     + (f", the fast path nearer the first surface on {results['outliers_fast_first']}"
                                        if results["depth_outliers"] else "")),
            ("search", f"{results['search_points_per_s']:.0f} deformed points/s (3 inits)"),
            (f"train step, {args.rays} rays, dense", f"{results['train_step_dense_s']:.2f} s"),
            (f"train step, {args.rays} rays, fast", f"{results['train_step_fast_s']:.2f} s")]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

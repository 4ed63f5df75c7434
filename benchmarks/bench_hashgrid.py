"""Hash-grid geometry vs the `cpu` preset's positional-encoding MLP: speed and how fast each learns detail.

    python benchmarks/bench_hashgrid.py [--seconds 60] [--threads 1] [--nets cpu,cpu-hash] [--json out.json]

1. Throughput on 16k canonical points: forward (no grad, as the tracer calls it),
   forward+backward, and forward + input gradient (create_graph) + backward, the
   eikonal / implicit-gradient pattern of training.
2. A direct fit of each geometry net to the built-in head's canonical surface for --seconds
   of wall time (evaluation not counted): surface points with normals (|f| and 1 - cos to the
   normal), near-surface points offset along the normal (f = offset), eikonal on points
   around the surface and in the box. Adam, lr 1e-3 (hash tables 1e-2). The hash grid opens
   its levels coarse-to-fine over the first 30 % of the budget.
   Error: mean angle between grad f and the mesh's vertex normal at the face-region
   vertices, i.e. those of the head's main component (eyeballs left out of fit and metric)
   with canonical z > 0.15 scaled units (the front of the head; the camera looks down -z).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch
import trimesh

from imavatar.fields import GeometryField, preset
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject

FACE_Z = 0.15  # scaled units; the front ~third of the head


def nets() -> dict:
    cpu = preset("cpu").geometry
    return {"cpu": cpu,
            "cpu-hash": replace(cpu, n_layers=2, hidden=64, n_freqs=0, encoding="hashgrid")}


def sdf_and_grad(field: GeometryField, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    x = x.requires_grad_(True)
    sdf = field.sdf(x)
    grad, = torch.autograd.grad(sdf.sum(), x, create_graph=True)
    return sdf, grad


def throughput(field: GeometryField, n: int = 16384, reps: int = 3) -> dict:
    x = torch.rand(n, 3) * 1.2 - 0.6

    def forward():
        with torch.no_grad():
            field.sdf(x)

    def backward():
        field.sdf(x).sum().backward()

    def double_backward():
        sdf, grad = sdf_and_grad(field, x.clone())
        (sdf.abs().mean() + ((grad.norm(dim=-1) - 1) ** 2).mean()).backward()

    out = {}
    for name, fn in [("forward", forward), ("fwd+bwd", backward), ("fwd+grad+bwd", double_backward)]:
        fn()  # warm-up
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = n / min(times)
    field.zero_grad(set_to_none=True)
    return out


def head_surface(n: int = 200_000):
    """-> surface points [n, 3], normals [n, 3], face-region vertices [K, 3] and their normals [K, 3]."""
    head = MorphableHead(resolve_subject("builtin:0"))
    with torch.no_grad():
        v = head.canonical_mesh().numpy()
    parts = trimesh.Trimesh(v, head.spec.faces, process=False).split(only_watertight=False)
    mesh = max(parts, key=lambda m: len(m.vertices))  # the head without its eyeballs
    if mesh.volume < 0:
        mesh.invert()  # outward normals
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=0)
    front = mesh.vertices[:, 2] > FACE_Z
    f32 = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    return f32(pts), f32(mesh.face_normals[face]), f32(mesh.vertices[front]), f32(mesh.vertex_normals[front])


def normal_error(field: GeometryField, verts: torch.Tensor, normals: torch.Tensor) -> float:
    _, grad = sdf_and_grad(field, verts.clone())
    cos = torch.nn.functional.cosine_similarity(grad.detach(), normals, dim=-1).clamp(-1, 1)
    return float(torch.rad2deg(torch.acos(cos)).mean())


def fit(field: GeometryField, surface, seconds: float, batch: int = 2048, checkpoints=(15, 30, 60)) -> dict:
    pts, nrm, verts, vnrm = surface
    table = [p for n, p in field.named_parameters() if n.startswith("hashgrid.")]
    mlp = [p for n, p in field.named_parameters() if not n.startswith("hashgrid.")]
    groups = [{"params": mlp, "lr": 1e-3}] + ([{"params": table, "lr": 1e-2, "eps": 1e-15}] if table else [])
    opt = torch.optim.Adam(groups)
    gen = torch.Generator().manual_seed(0)
    marks = sorted({c for c in checkpoints if c < seconds} | {seconds})
    errors, steps, elapsed = {}, 0, 0.0
    while marks:
        t0 = time.perf_counter()
        field.set_progress(min(1.0, elapsed / (0.3 * seconds)))
        i = torch.randint(len(pts), (batch,), generator=gen)
        s, n = pts[i], nrm[i]
        d = 0.02 * torch.randn(batch, 1, generator=gen)
        around = s + 0.05 * torch.randn(batch, 3, generator=gen)
        box = torch.rand(batch // 2, 3, generator=gen) * 2 - 1
        sdf, grad = sdf_and_grad(field, torch.cat([s, s + d * n, around, box]))
        on, near = sdf[:batch], sdf[batch:2 * batch]
        loss = (10 * (on.abs().mean() + (near - d[:, 0]).abs().mean())
                + (1 - torch.nn.functional.cosine_similarity(grad[:batch], n, dim=-1)).mean()
                + 0.1 * ((grad[2 * batch:].norm(dim=-1) - 1) ** 2).mean())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        steps += 1
        elapsed += time.perf_counter() - t0
        if elapsed >= marks[0]:
            errors[f"{marks.pop(0):g}s"] = normal_error(field, verts, vnrm)
    return {"steps": steps, "normal_error_deg": errors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="fit budget per net (wall seconds)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--nets", default="cpu,cpu-hash", help=f"comma-separated, of {sorted(nets())}")
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    surface = head_surface()
    print(f"face region: {len(surface[2])} vertices with z > {FACE_Z}; {args.threads} thread(s)")
    results = {}
    for name in args.nets.split(","):
        torch.manual_seed(0)
        field = GeometryField(nets()[name])
        row = {"params": sum(p.numel() for p in field.parameters())}
        if not args.no_throughput:
            row["points_per_s"] = throughput(field)
        row.update(fit(field, surface, args.seconds))
        results[name] = row
        print(name, json.dumps(row))
    print("\n| net | params | forward pts/s | fwd+bwd pts/s | fwd+grad+bwd pts/s | fit steps | normal error (deg) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, row in results.items():
        tp = row.get("points_per_s", {})
        speeds = " | ".join(f"{tp[k]:,.0f}" if k in tp else "-" for k in ("forward", "fwd+bwd", "fwd+grad+bwd"))
        errs = ", ".join(f"{k}: {v:.1f}" for k, v in row["normal_error_deg"].items())
        print(f"| {name} | {row['params']:,} | {speeds} | {row['steps']} | {errs} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()

"""The web-sized glTF export of a trained avatar: file size, counts, time, memory, validity, and how
close three.js draws it to the library's own mesh.

    python benchmarks/bench_export.py [--ckpt /tmp/share/demo_ckpt.pt] [--variants web,full]
                                      [--variant NAME=FLAGS] [--three PATH] [--no-render] [--out DIR]
                                      [--json out.json]

Each variant runs `imavatar export CKPT --out DIR/VARIANT.glb --html` in a fresh process with
OMP_NUM_THREADS=1; its wall time and peak resident memory come from os.wait4 of that process
(the page costs well under a second of it). Variants:
  web   the default: decimated to ~20k faces, a 1024 px texture and normal map baked from the
        full-resolution surface, sparse quantised morph targets
  full  --full --texture vertex --no-quantize: every face of the 256^3 mesh, vertex colours and
        dense float targets (what the export wrote by default before, from the same mesh)
The Khronos glTF-Validator (tests/export/web, scripts/setup_web.sh) checks each file. Render:
each variant's page in headless Chromium at 512 px, from the data's front camera, lit by the
avatar's learned light, against (a) the library's own mesh view in the same pose (the canonical
level set at --mesh-res 256, per-vertex colours from avatar.bake, the viewer's CPU rasteriser,
shaded with the same light) and (b) the avatar's implicit render (sphere tracing, the fast
tracer). PSNR over the pixels either image covers. Targets: web <= 8 MB, < 60 s, < 1 GB, 0
errors, and against the implicit render within 1 dB of the mesh view's PSNR.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "export"))  # the DevTools-protocol Chromium driver of the tests
WEB = ROOT / "tests" / "export" / "web"
VARIANTS = {"web": [], "full": ["--full", "--texture", "vertex", "--no-quantize"]}
SIZE, FOCAL = 512, 2.8  # image pixels; fx / size of the data's default framing (viewer/camera.py DEFAULT_FOCAL)
# a pose the page's sliders can reach: (name, value) in the vocabulary of --set
POSE = [("expr0", 1.5), ("expr1", -1.0), ("expr3", 1.0), ("jaw_pitch", 0.25), ("neck_yaw", 0.2)]
TARGETS = {"MB": 8.0, "s": 60.0, "GB": 1.0}


def run_export(ckpt: str, out: Path, extra: list[str], three: str | None) -> dict:
    """One export in a fresh process -> wall seconds, peak RSS (GB), its last output line."""
    cmd = [sys.executable, "-m", "imavatar", "export", ckpt, "--out", str(out), "--html", "--device", "cpu", *extra]
    if three:
        cmd += ["--three", three]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stdout = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"export failed ({proc.returncode}): {' '.join(cmd)}")
    return {"s": wall, "GB": usage.ru_maxrss / 2**20, "line": stdout.strip().splitlines()[-1]}


def glb_facts(path: Path) -> dict:
    """Counts from the file itself: vertices, faces, morph targets (how many sparse), image bytes."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"]
    targets = prim.get("targets", [])
    views = doc["bufferViews"]
    return {"MB": len(data) / 1e6, "vertices": acc[prim["attributes"]["POSITION"]]["count"],
            "faces": acc[prim["indices"]]["count"] // 3, "targets": len(targets),
            "sparse": sum("sparse" in acc[t["POSITION"]] for t in targets),
            "image_MB": sum(views[i["bufferView"]]["byteLength"] for i in doc.get("images", [])) / 1e6}


def validate(path: Path) -> dict:
    out = subprocess.run(["node", str(WEB / "validate.mjs"), str(path)], capture_output=True, text=True, cwd=WEB,
                         timeout=120)
    if out.returncode != 0:
        return {"errors": None, "warnings": None}
    issues = json.loads(out.stdout)["issues"]
    return {"errors": issues["numErrors"], "warnings": issues["numWarnings"]}


def pose_vectors() -> tuple[np.ndarray, np.ndarray]:
    from imavatar.morphable.named import set_value

    expr, pose = np.zeros(50), np.zeros(15)
    for name, value in POSE:
        set_value(expr, pose, name, value)
    return expr, pose


def reference_render(ckpt: str) -> np.ndarray:
    """The library's mesh of the avatar in POSE, shaded by its learned light (or the viewer's lights)
    -> [S, S, 3] in [0, 1]."""
    import torch

    from imavatar.export.narrowband import band_canonical_mesh
    from imavatar.extract.avatar_mesh import bake_mesh, posed_vertices
    from imavatar.fields.shading import sh_basis
    from imavatar.mesh_utils import vertex_normals
    from imavatar.train.model_io import load_trained_avatar
    from viewer.camera import ViewCamera, look_at
    from viewer.reference_raster import rasterize
    from viewer.shading import BACKGROUND, shade

    avatar = load_trained_avatar(ckpt).avatar
    mesh = band_canonical_mesh(avatar, 256)  # = extract's canonical_mesh(avatar, 256), without the dense grid
    baked = bake_mesh(avatar, mesh)
    expr, pose = pose_vectors()
    cond = avatar.condition(torch.tensor(expr, dtype=torch.float32)[None], torch.tensor(pose, dtype=torch.float32)[None])
    v = posed_vertices(avatar, baked, cond).double().numpy()
    camera = ViewCamera(look_at(np.array([0.0, 0.0, 4.0]), np.zeros(3)), np.array([-FOCAL, FOCAL, 0.5, 0.5]),
                        (SIZE, SIZE))
    frag = rasterize(v, baked.faces, camera)
    hit = frag.face >= 0
    corners = baked.faces[frag.face[hit]]
    n = np.einsum("mk,mkd->md", frag.bary[hit], vertex_normals(v, baked.faces)[corners])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(frag.front[hit][:, None], n, -n)  # the camera looks down -z: world = camera frame
    colors = baked.fields["rgb"].double().numpy()
    albedo = np.einsum("mk,mkd->md", frag.bary[hit], colors[corners])
    shading = getattr(avatar.texture, "shading", None)
    image = np.empty((SIZE, SIZE, 3))
    image[:] = BACKGROUND
    if shading is None:
        image[hit] = shade(albedo, n)
    else:  # the export's light: the learned SH over the exposure-scaled albedo avatar.bake gives
        exposure = shading.exposure(baked.fields["normal"]).detach().double().numpy()
        coeffs = shading.coeffs.detach().double().numpy() / exposure
        irradiance = (sh_basis(torch.as_tensor(n)).numpy()[:, :, None] * coeffs[None]).sum(1)
        image[hit] = np.clip(albedo * irradiance, 0, 1)
    return image


def implicit_render(ckpt: str) -> np.ndarray:
    """The avatar itself (its sphere-traced implicit render) in POSE from the same camera -> [S, S, 3]."""
    import torch

    from imavatar.render.renderer import render_image
    from imavatar.train.model_io import load_trained_avatar
    from viewer.camera import look_at
    from viewer.shading import BACKGROUND

    avatar = load_trained_avatar(ckpt).avatar
    expr, pose = pose_vectors()
    cond = avatar.condition(torch.tensor(expr, dtype=torch.float32)[None], torch.tensor(pose, dtype=torch.float32)[None])
    K = torch.tensor([[-FOCAL * SIZE, 0, SIZE / 2], [0, FOCAL * SIZE, SIZE / 2], [0, 0, 1]], dtype=torch.float32)
    world_mat = torch.tensor(look_at(np.array([0.0, 0.0, 4.0]), np.zeros(3)), dtype=torch.float32)
    with torch.no_grad():
        out = render_image(avatar, cond, world_mat, K, SIZE, SIZE, background=BACKGROUND)
    return out["rgb"].clamp(0, 1).double().numpy()


def page_render(page: Path, profile: Path) -> np.ndarray:
    import io

    from chromium import Chromium
    from PIL import Image

    fov = float(np.degrees(2 * np.arctan(0.5 / FOCAL)))
    setting = ",".join(f"{k}:{v}" for k, v in POSE)
    with Chromium(profile, SIZE, SIZE) as browser:
        title = browser.open(f"{page.as_uri()}#size={SIZE}&camera=0,0,1,{fov}&set={setting}")
        if title != "ready":
            raise SystemExit(f"{page}: {title}")
        png = browser.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64) / 255


def psnr_covered(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR over the pixels that either image draws (not the shared background)."""
    from viewer.shading import BACKGROUND

    bg = np.asarray(BACKGROUND)
    covered = (np.abs(a - bg).max(-1) > 2 / 255) | (np.abs(b - bg).max(-1) > 2 / 255)
    mse = float(((a - b) ** 2)[covered].mean())
    return 10 * np.log10(1 / max(mse, 1e-12))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", default="/tmp/share/demo_ckpt.pt")
    p.add_argument("--variants", default="web,full")
    p.add_argument("--variant", action="append", default=[], metavar="NAME=FLAGS",
                   help="another variant, e.g. 'png=--image-format png' (repeatable; add NAME to --variants)")
    p.add_argument("--three", default=None, help="the npm package three (default: the export's own default, "
                                                 "else tests/export/web's)")
    p.add_argument("--no-render", action="store_true", help="skip the Chromium and reference renders")
    p.add_argument("--out", default=None, help="folder for the exports and images (default: a temporary one)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    three = args.three
    if three is None:
        from imavatar.errors import ImavatarError
        from imavatar.export.web import find_three
        try:
            find_three()
        except ImavatarError:
            three = str(WEB / "node_modules" / "three")
    variants = dict(VARIANTS)
    for item in args.variant:
        name, _, flags = item.partition("=")
        variants[name] = flags.split()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench_export_"))
    out.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name in args.variants.split(","):
        glb = out / f"{name}.glb"
        row = run_export(args.ckpt, glb, variants[name], three)
        row.update(glb_facts(glb))
        row.update(validate(glb))
        rows[name] = row
        print(f"{name}: {row['line']}", flush=True)
    if not args.no_render:
        from PIL import Image

        ref, implicit = reference_render(args.ckpt), implicit_render(args.ckpt)
        for name, image in (("reference", ref), ("implicit", implicit)):
            Image.fromarray((image * 255).round().astype(np.uint8)).save(out / f"{name}.png")
        mesh_view = psnr_covered(ref, implicit)
        for name, row in rows.items():
            img = page_render(out / f"{name}.html", out / f"profile_{name}")
            Image.fromarray((img * 255).round().astype(np.uint8)).save(out / f"threejs_{name}.png")
            row["psnr"], row["psnr_implicit"] = psnr_covered(img, ref), psnr_covered(img, implicit)

    print(f"\nimavatar export {args.ckpt} (one core; images and files in {out})")
    print("PSNR: three.js against the library's mesh view, and each against the implicit render (dB)")
    print(f"{'variant':8} {'MB':>6} {'images MB':>9} {'vertices':>8} {'faces':>7} {'targets':>7} {'sparse':>6} "
          f"{'time s':>7} {'peak GB':>7} {'errors':>6} {'warn':>5} {'vs mesh':>7} {'vs impl':>7}")
    for name, r in rows.items():
        print(f"{name:8} {r['MB']:6.2f} {r['image_MB']:9.2f} {r['vertices']:8d} {r['faces']:7d} {r['targets']:7d} "
              f"{r['sparse']:6d} {r['s']:7.1f} {r['GB']:7.2f} {str(r['errors']):>6} {str(r['warnings']):>5} "
              f"{r.get('psnr', float('nan')):7.2f} {r.get('psnr_implicit', float('nan')):7.2f}")
    if not args.no_render:
        print(f"{'mesh view':8} {'':>6} {'':>9} {'':>8} {'':>7} {'':>7} {'':>6} {'':>7} {'':>7} {'':>6} {'':>5} "
              f"{'':>7} {mesh_view:7.2f}")
    if "web" in rows:
        w = rows["web"]
        checks = [f"size {w['MB']:.2f} MB <= {TARGETS['MB']:g}", f"time {w['s']:.1f} s < {TARGETS['s']:g}",
                  f"memory {w['GB']:.2f} GB < {TARGETS['GB']:g}", f"validator errors {w['errors']} == 0"]
        ok = [w["MB"] <= TARGETS["MB"], w["s"] < TARGETS["s"], w["GB"] < TARGETS["GB"], w["errors"] == 0]
        if "full" in rows:
            f = rows["full"]
            checks.append(f"size ratio full/web {f['MB'] / w['MB']:.1f}x, time ratio {f['s'] / w['s']:.2f}x")
            ok.append(True)
        if "psnr" in w:
            checks.append(f"against the implicit render: web {w['psnr_implicit']:.2f} dB within 1 dB of the mesh "
                          f"view's {mesh_view:.2f} dB")
            ok.append(w["psnr_implicit"] >= mesh_view - 1.0)
        for text, good in zip(checks, ok):
            print(f"  {'ok ' if good else 'MISS'} {text}")
    if args.json:
        facts = {k: {kk: vv for kk, vv in r.items() if kk != "line"} for k, r in rows.items()}
        if not args.no_render:
            facts["mesh_view"] = {"psnr_implicit": mesh_view}
        Path(args.json).write_text(json.dumps(facts, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The export in real clients: the Khronos glTF-Validator and three.js in headless Chromium.

Both need scripts/setup_web.sh (Chromium, and the npm packages in tests/export/web). The
screenshots stay in pytest's tmp_path (pytest keeps the last three runs' folders).
"""
from __future__ import annotations

import functools
import json
import subprocess
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from chromium import Chromium
from export_helpers import CHROMIUM, WEB, have_web
from PIL import Image
from test_export_numeric import export, write_flame_params

pytestmark = pytest.mark.browser
READY, WHY = have_web()
needs_web = pytest.mark.skipif(not READY, reason=WHY)
SIZE = 256


def validate(path: Path) -> dict:
    out = subprocess.run(["node", str(WEB / "validate.mjs"), str(path)], capture_output=True, text=True,
                         timeout=60, cwd=WEB)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@needs_web
def test_validator_reports_no_errors(tmp_path, head_npz, checkpoint):
    write_flame_params(tmp_path / "flame_params.json", np.ones((2, 50)) * 0.5, np.full((2, 15), 0.1))
    export(head_npz, tmp_path / "anim.glb", "--animation", str(tmp_path / "flame_params.json"))
    export(head_npz, tmp_path / "uv.glb", "--texture", "uv", "--texture-size", "64", "--decimate", "600")
    export(checkpoint, tmp_path / "ckpt.glb", "--mesh-res", "24", "--device", "cpu", "--pose-correctives", "none",
           "--texture", "uv", "--texture-size", "32")
    for name in ("anim.glb", "uv.glb", "ckpt.glb"):
        report = validate(tmp_path / name)
        issues = report["issues"]
        print(name, {k: issues[k] for k in ("numErrors", "numWarnings", "numInfos", "numHints")})
        assert issues["numErrors"] == 0, [m for m in issues["messages"] if m["severity"] == 0][:5]
        assert issues["numWarnings"] == 0, issues["messages"][:5]


class _Handler(SimpleHTTPRequestHandler):
    """Serves tests/export/web, and /model/NAME from the model folder."""

    model_dir: Path = Path(".")

    def translate_path(self, path: str) -> str:
        if path.startswith("/model/"):
            return str(self.model_dir / Path(path.split("?")[0]).name)
        return super().translate_path(path)

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def server(tmp_path):
    handler = type("Handler", (_Handler,), {"model_dir": tmp_path})
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(WEB)))
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def screenshot(browser: Chromium, url: str, out: Path) -> np.ndarray:
    """index.html's frame once it says so in its title (textures decode after the load event)."""
    title = browser.open(url, done=("rendered",))
    assert title == "rendered", title
    out.write_bytes(browser.screenshot())
    return np.asarray(Image.open(out).convert("RGB"), np.float64)


@needs_web
@pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} is missing (run scripts/setup_web.sh)")
def test_threejs_renders_expression_and_jaw(tmp_path, server, head_npz):
    # unlit: index.html has no lights (the --html page's lighting is tested in test_export_page.py)
    glb, _ = export(head_npz, tmp_path / "avatar.glb", "--expressions", "4", "--material", "unlit")
    h, cx, cy = 0.1, 0.0, 0.0
    base = f"{server}/index.html?model=/model/avatar.glb&size={SIZE}&cx={cx}&cy={cy}&h={h}"
    with Chromium(tmp_path / "profile", SIZE, SIZE) as browser:
        neutral = screenshot(browser, base, tmp_path / "neutral.png")
        posed = screenshot(browser, base + "&expr=2.0&jaw=0.35", tmp_path / "expr_jaw.png")
    assert neutral.shape == (SIZE, SIZE, 3)
    assert (neutral.sum(-1) > 30).mean() > 0.3, "the head did not render"

    # where the mouth is on screen: front vertices that expr_00 moves or the jaw carries
    v = glb.accessor(glb.primitive["attributes"]["POSITION"])
    moved = np.linalg.norm(glb.accessor(glb.primitive["targets"][0]["POSITION"]), axis=1) > 1e-4
    joints, weights = (glb.accessor(glb.primitive["attributes"][k]) for k in ("JOINTS_0", "WEIGHTS_0"))
    jaw = (weights * (joints == 2)).sum(1) > 0.5
    front = v[:, 2] > 0
    col = ((v[:, 0] - cx) / h + 1) * SIZE / 2
    row = (1 - (v[:, 1] - cy) / h) * SIZE / 2

    def box(sel):
        r0, r1 = int(row[sel].min()), int(np.ceil(row[sel].max()))
        c0, c1 = int(col[sel].min()), int(np.ceil(col[sel].max()))
        return slice(max(r0, 0), min(r1, SIZE)), slice(max(c0, 0), min(c1, SIZE))

    diff = np.abs(posed - neutral).sum(-1)
    mouth = diff[box(front & (moved | jaw))]
    forehead = diff[box(front & (v[:, 1] > 0.6 * 0.08))]
    print(f"changed pixels: mouth {np.mean(mouth > 30):.2%}, forehead {np.mean(forehead > 30):.2%}")
    assert np.mean(mouth > 30) > 0.05
    assert np.mean(forehead > 30) < 0.01

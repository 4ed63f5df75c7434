"""The web-sized default export of a built-in head as a self-contained page: the file inside it passes
the Khronos glTF-Validator with the requested size and its textures, and the page, opened offline from
a file:// URL in headless Chromium, draws the head, follows its sliders the way the rig's
specification says (tests/export/test_export_numeric.py's glTF skinning in numpy), and asks the
network for nothing. Needs scripts/setup_web.sh."""
from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest
from chromium import Chromium
from export_helpers import CHROMIUM, WEB, Glb, have_web
from test_export_numeric import export, gltf_posed
from test_export_web import validate

pytestmark = pytest.mark.browser
READY, WHY = have_web()
needs_web = pytest.mark.skipif(not READY or not CHROMIUM.is_file(), reason=WHY or f"{CHROMIUM} is missing")
FACES = 3000
THREE = WEB / "node_modules" / "three"


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """builtin:0 exported with the defaults but a smaller size and texture, as a page only."""
    out = tmp_path_factory.mktemp("page")
    html = out / "head.html"
    from imavatar.cli import main
    assert main(["export", "builtin:0", "--out", str(html), "--faces", str(FACES), "--texture-size", "256",
                 "--three", str(THREE)]) == 0
    assert [p.name for p in out.iterdir()] == ["head.html"]  # the page is all there is
    text = html.read_text()
    glb = out / "inside.glb"
    glb.write_bytes(base64.b64decode(re.search(r'<script type="application/octet-stream" id="glb">([^<]*)</script>',
                                               text).group(1)))
    config = json.loads(re.search(r'<script type="application/json" id="config">(.*?)</script>', text, re.S)
                        .group(1).replace("<\\/", "</"))
    return html, glb, config


@needs_web
def test_default_export_is_web_sized_valid_and_textured(page):
    _, path, config = page
    report = validate(path)["issues"]
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"][:5]
    glb = Glb(path)
    faces = glb.accessor(glb.primitive["indices"]).size // 3
    assert 0.85 * FACES <= faces <= 1.15 * FACES
    material = glb.json["materials"][0]
    assert "baseColorTexture" in material["pbrMetallicRoughness"] and "normalTexture" in material
    assert {"TEXCOORD_0", "TANGENT"} <= set(glb.primitive["attributes"])
    assert glb.image(0).shape == (256, 256, 3) and config["rig"]["material"].startswith("lit")
    assert "KHR_mesh_quantization" in glb.json["extensionsRequired"]


@needs_web
def test_page_sliders_move_the_head_offline_as_the_rig_says(page, tmp_path):
    html, path, config = page
    with Chromium(tmp_path / "profile", 256, 256) as browser:
        title = browser.open(html.as_uri() + "#size=256&selftest")
        result = json.loads(browser.evaluate("document.getElementById('selftest').textContent") or "{}")
        requests = browser.network_requests()
        (tmp_path / "page.png").write_bytes(browser.screenshot())
    assert title == "selftest done", title
    assert requests == []
    assert result["textured"] and result["normal_map"] and result["three"] == "170"
    print(f"changed pixels {result['changed_pixels']} of {result['pixels']}")
    assert result["changed_pixels"] > 0.005 * result["pixels"]
    # three.js's skinning of the probed vertices, before and after the sliders, against the specification's
    glb = Glb(path)
    expr, pose = np.asarray(result["expression"]), np.asarray(result["pose"])
    assert expr[0] == 2.0 and pose[6] == 0.3  # expr0 and jaw_pitch moved by their sliders
    probe = result["probe"]
    for params, seen in (((np.zeros(50), np.zeros(15)), result["before"]), ((expr, pose), result["after"])):
        want = gltf_posed(glb, config["rig"], *params)[probe]
        np.testing.assert_allclose(np.asarray(seen), want, atol=2e-6)
    assert np.linalg.norm(np.subtract(result["after"][0], result["before"][0])) > 1e-3

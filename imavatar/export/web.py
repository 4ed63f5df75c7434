"""The self-contained web page of an export: the .glb (base64), its rig and three.js in one
.html that opens from a file:// URL with no network.

three.js ships as ES modules (build/three.module.min.js, the loaders under examples/jsm)
that import each other by bare and relative specifiers. The page's import map sends every
specifier to a data: URL holding that module's text; relative imports (which a data: URL
cannot resolve) are rewritten to the bare "three/addons/..." names the map knows.
"""
from __future__ import annotations

import base64
import json
import re
import sys
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from .page import PAGE

THREE_VERSION = "0.170.0"  # the version scripts/setup_three.sh installs (and the tests pin)
ADDONS = ("loaders/GLTFLoader.js", "controls/OrbitControls.js")
SETUP_HINT = ("run scripts/setup_three.sh (npm install three@{v} into {dir}) or pass --three PATH, the folder of "
              "the npm package three")
_IMPORT = re.compile(r"""((?:\bfrom|\bimport)\s*\(?\s*)(['"])([^'"]+)\2""")


def default_three_dir() -> Path:
    """Where scripts/setup_three.sh installs three.js: beside the Python environment's other shared
    files (the shaders go to share/imavatar/shaders)."""
    return Path(sys.prefix) / "share" / "imavatar" / "web" / "node_modules" / "three"


def find_three(path: str | Path | None = None) -> Path:
    """The three package folder (holding package.json, build/, examples/jsm/): `path` (the package, or a
    folder with node_modules/three) or the default install. Missing: one line saying how to install it."""
    where = default_three_dir() if path is None else Path(path)
    for candidate in (where, where / "node_modules" / "three"):
        if (candidate / "build" / "three.module.min.js").is_file() and (candidate / "examples" / "jsm").is_dir():
            return candidate
    hint = SETUP_HINT.format(v=THREE_VERSION, dir=default_three_dir().parents[1])
    flag = "--three " if path is not None else ""
    raise ImavatarError(f"{flag}{where}: three.js not found (expected build/three.module.min.js); {hint}")


def three_version(three: Path) -> str:
    try:
        return str(json.loads((three / "package.json").read_text())["version"])
    except (OSError, ValueError, KeyError):
        return "unknown"


def addon_modules(three: Path, entries=ADDONS) -> dict[str, str]:
    """{bare specifier: module text} of the addons `entries` and every addon they import, with relative
    imports rewritten to bare specifiers."""
    jsm = three / "examples" / "jsm"
    out: dict[str, str] = {}
    todo = list(entries)
    while todo:
        rel = todo.pop()
        spec = f"three/addons/{rel}"
        if spec in out:
            continue
        path = jsm / rel
        try:
            text = path.read_text(encoding="utf-8")
        except OSError:
            raise ImavatarError(f"{path}: a three.js module is missing; {SETUP_HINT.format(v=THREE_VERSION, dir=default_three_dir().parents[1])}") from None

        def bare(m: re.Match) -> str:
            target = m.group(3)
            if not target.startswith("."):
                return m.group(0)
            resolved = (Path(rel).parent / target).as_posix()
            parts: list[str] = []
            for part in resolved.split("/"):
                if part == "..":
                    parts.pop()
                elif part not in (".", ""):
                    parts.append(part)
            todo.append("/".join(parts))
            return f"{m.group(1)}{m.group(2)}three/addons/{'/'.join(parts)}{m.group(2)}"

        out[spec] = _IMPORT.sub(bare, text)
    return out


def import_map(three: Path) -> str:
    """The page's import map: 'three' and the addons as data: URLs (JSON text)."""
    modules = {"three": (three / "build" / "three.module.min.js").read_text(encoding="utf-8")}
    modules.update(addon_modules(three))
    data = {k: "data:text/javascript;base64," + base64.b64encode(v.encode()).decode() for k, v in modules.items()}
    return json.dumps({"imports": data})


# Y_k's constant over three.js's irradiance constant (shGetIrradianceAt in three's lights_pars_begin), in
# imavatar.fields.shading.sh_basis order: band 0, band 1 (y, z, x), band 2 (xy, yz, 3z^2 - 1, xz, x^2 - y^2)
_SH_Y = np.array([0.282095, 0.488603, 0.488603, 0.488603, 1.092548, 1.092548, 0.315392, 1.092548, 0.546274])
_SH_THREE = np.array([0.886227, 1.023328, 1.023328, 1.023328, 0.858086, 0.858086, 0.247708, 0.858086, 0.429043])


def three_light_probe(coeffs: np.ndarray) -> list[list[float]]:
    """Per-channel SH irradiance coefficients [9, 3] (s(n) = sum_k c_k Y_k(n)) -> the coefficients of a
    three.js LightProbe that lights a Lambert material with exactly albedo * s(n): three.js shades with
    albedo / pi * shGetIrradianceAt(n, L), whose polynomial terms are Y_k's up to a constant each."""
    L = np.pi * np.asarray(coeffs, np.float64) * (_SH_Y / _SH_THREE)[:, None]
    return L.tolist()


def page_html(glb: bytes, rig: dict, three: Path) -> str:
    """The page: the glb and rig inline, three.js inline (import map of data: URLs)."""
    lighting = rig.get("lighting") or {}
    config = {"rig": rig, "probe": three_light_probe(lighting["coefficients"]) if lighting.get("model") == "sh9"
              else None}
    license_text = (three / "LICENSE").read_text(encoding="utf-8") if (three / "LICENSE").is_file() else "MIT"
    fill = {
        "%%TITLE%%": _html_escape(f"imavatar: {rig.get('source', 'avatar')}"),
        "%%THREE_VERSION%%": three_version(three),
        "%%THREE_LICENSE%%": license_text.replace("--", "- -"),
        "%%IMPORTMAP%%": import_map(three),
        "%%CONFIG%%": json.dumps(config).replace("</", "<\\/"),
        "%%GLB%%": base64.b64encode(glb).decode(),
    }
    return re.sub(r"%%[A-Z_]+%%", lambda m: fill[m.group(0)], PAGE)  # one pass: inserted text is not rescanned


def _html_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")

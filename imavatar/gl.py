"""OpenGL helpers of the library and the viewer: the headless (EGL) context, and finding and
compiling the GLSL programs in `shaders/` (one file per program; every program is there).

A file holds every stage of its program, split with `#if defined VERTEX_SHADER` /
`#elif defined FRAGMENT_SHADER`; the loader compiles it once per stage with that
define inserted after the `#version` line, followed by `#line 2` so the driver's line
numbers are the file's.

Where the files are, in order:
  1. the source tree: <repo>/shaders, beside the `imavatar` package;
  2. package data: importlib.resources `imavatar/shaders` or `viewer/shaders` (a wheel that maps shaders/ there);
  3. the data-files install location <prefix>/share/imavatar/shaders.
"""
from __future__ import annotations

import re
import sys
from importlib import resources
from pathlib import Path

from .errors import ImavatarError

STAGES = {"vertex_shader": "VERTEX_SHADER", "fragment_shader": "FRAGMENT_SHADER"}


class ShaderError(ImavatarError):
    """A shader file is missing or does not compile/link."""


def egl_context(who: str, hint: str = ""):
    """A new standalone moderngl context on EGL (no display needed); an ImavatarError that starts
    with `who` when the machine has no EGL driver. One process must not mix it with a GLX context."""
    import moderngl

    try:
        return moderngl.create_context(standalone=True, backend="egl")
    except Exception as err:  # the driver's own exception types vary
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ImavatarError(f"{who}: cannot create a headless OpenGL (EGL) context ({first})"
                            + (f"; {hint}" if hint else "")) from None


def _candidates() -> list[Path]:
    here = Path(__file__).resolve().parent  # this module's folder, even when installed as a namespace package
    out = [here.parent / "shaders"]
    for package in ("imavatar", "viewer"):
        try:
            out.append(Path(str(resources.files(package) / "shaders")))
        except Exception:  # not importable as a resource package (e.g. an editable namespace install)
            pass
    out.append(Path(sys.prefix) / "share" / "imavatar" / "shaders")
    return out


def shader_dir() -> Path:
    """The first folder that holds the .glsl files."""
    for folder in _candidates():
        if (folder / "mesh.glsl").is_file():
            return folder
    raise ShaderError("shaders not found; looked in " + ", ".join(str(p) for p in _candidates()))


def stage_source(text: str, stage: str, defines: dict | None = None) -> str:
    """The source of one stage: `#define <STAGE>` (and `defines`) after the #version line, then `#line 2`."""
    first, sep, rest = text.partition("\n")
    if not first.startswith("#version"):
        raise ShaderError("shader must start with a #version line")
    extra = "".join(f"#define {k} {v}\n" for k, v in (defines or {}).items())
    return f"{first}\n#define {STAGES[stage]}\n{extra}#line 2\n{rest}"


def _first_error(message: str) -> str:
    """moderngl's multi-line log -> '<stage>: <first error line>'."""
    lines = [ln.strip() for ln in str(message).splitlines() if ln.strip()]
    stage = next((ln.replace("_", " ") for ln in lines if ln in STAGES), None)
    errors = [ln for ln in lines if re.search(r"error", ln, re.IGNORECASE) and not ln.startswith("GLSL Compiler")]
    text = errors[0] if errors else (lines[-1] if lines else "unknown error")
    text = re.sub(r"\s+", " ", text)
    return f"{stage}: {text}" if stage else text


def load_program(ctx, name: str, folder: Path | None = None, defines: dict | None = None):
    """Compile and link shaders/<name>.glsl into a moderngl Program; ShaderError otherwise.

    defines: extra preprocessor constants, e.g. {"WIDTH_LOG2": 10}.
    """
    import moderngl

    path = (folder or shader_dir()) / f"{name}.glsl"
    if not path.is_file():
        raise ShaderError(f"{path}: shader file not found")
    text = path.read_text(encoding="utf-8")
    try:
        sources = {stage: stage_source(text, stage, defines) for stage in STAGES}
    except ShaderError as err:
        raise ShaderError(f"{path}: {err}") from None
    try:
        return ctx.program(**sources)
    except moderngl.Error as err:
        raise ShaderError(f"{path}: GLSL compile/link error: {_first_error(err)}") from None

"""Tracer settings (dense reference and mesh-seeded fast path)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import check_options, choice


@dataclass
class TracerConfig:
    # ---- scene
    bounding_radius: float = 1.2
    """rays are traced inside this sphere (scaled units; the scaled head is ~0.64 wide)"""
    bounding_center: tuple = (0.0, 0.0, 0.0)
    """centre of that sphere"""
    # ---- dense reference tracer
    n_samples: int = 64
    """uniform samples per ray for rays sphere tracing did not resolve (IDR: 100)"""
    secant_steps: int = 8
    """secant refinement steps once a sign change is bracketed"""
    sphere_steps: int = 10
    """sphere-tracing steps before falling back to sampling (0 = sampling only)"""
    sphere_eps: float = 5e-5
    """a sphere-traced point with |sdf| below this is on the surface"""
    sphere_safety: float = 0.9
    """step = safety * sdf: the canonical sdf is only approximately a deformed-space distance"""
    chunk: int = 16384
    """points per network call (bounds memory)"""
    # ---- fast path
    mesh_resolution: int = 64
    """marching-cubes grid of the coarse canonical mesh (over the occupied box)"""
    mesh_refresh_every: int = 200
    """training calls between coarse-mesh refreshes"""
    mesh_stale_fraction: float = 0.05
    """refresh early when more than this fraction of mesh-hit rays fail to refine (the sdf moved)"""
    newton_steps: int = 12
    """quasi-Newton steps on F(x_c) = 0 from the mesh seed (exact Jacobian at the seed); a ray stops
    iterating once it converged, so the limit costs only the slow ones. The template prior's
    trilinear E, P, W have kinks at grid faces that slow convergence: 7-10% of mesh hits failed
    to refine within 6 steps (forcing a coarse-mesh refresh every step), 1% within 12"""
    newton_tol: float = 1e-5
    """a refined hit is accepted when |F| drops below this"""
    newton_max_residual: float = 0.1
    """refinement of a seed whose |F| exceeds this is abandoned (handed to the local march)"""
    band_px: float = 2.0
    """mesh misses within this many pixels of a mesh hit get a local march"""
    local_samples: int = 8
    """samples of that local march"""
    local_window: float = 0.1
    """half-length of the local march window around the mesh depth (scaled units)"""
    rasterizer: str = choice("gl", ("gl", "cpu"))
    """'gl' (moderngl, headless EGL) or 'cpu' (brute-force ray casting, small meshes only)"""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "tracer config") -> "TracerConfig":
        check_options(cls, data, source)
        values = dict(data)
        if "bounding_center" in values:
            values["bounding_center"] = tuple(float(c) for c in values["bounding_center"])
        return cls(**values)

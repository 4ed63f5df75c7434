"""Layer 4: rays, the dense reference tracer, the mesh-seeded fast path, analytic gradients."""
from .coarse_mesh import CoarseMesh, build_coarse_mesh
from .config import TracerConfig
from .dense import trace_dense
from .fast import trace_fast
from .implicit_grad import attach_nonsurface_gradient, attach_surface_gradient, implicit_step
from .march import TraceResult
from .normals import deformed_normal
from .rays import Rays, sphere_intersection
from .renderer import TRACERS, RayOutputs, Renderer, render_image

__all__ = [
    "CoarseMesh", "build_coarse_mesh", "TracerConfig", "TraceResult", "trace_dense", "trace_fast",
    "attach_nonsurface_gradient", "attach_surface_gradient", "implicit_step", "deformed_normal", "Rays",
    "sphere_intersection", "TRACERS", "RayOutputs", "Renderer", "render_image",
]

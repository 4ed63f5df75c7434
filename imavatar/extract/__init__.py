"""Mesh extraction from a signed distance field."""
from .marching import extract_mesh

__all__ = ["extract_mesh"]

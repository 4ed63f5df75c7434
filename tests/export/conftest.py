"""Fixtures of the export tests; they live in export_helpers beside the helpers they use."""
from export_helpers import checkpoint, head_npz, head_spec  # noqa: F401

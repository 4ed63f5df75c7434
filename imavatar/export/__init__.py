"""Animatable glTF export: skeleton, expression morph targets, pose correctives, baked textures, a web page."""
from .pipeline import ExportOptions, ExportResult, export_avatar
from .rig import ExportRig, joint_locals, morph_weights, pose_feature_weights, rig_from_baked, rig_from_head

__all__ = ["ExportOptions", "ExportResult", "export_avatar", "ExportRig", "joint_locals", "morph_weights",
           "pose_feature_weights", "rig_from_baked", "rig_from_head"]

"""The built-in procedural head: a FLAME-structured morphable head made by our own code.

FLAME itself may not be redistributed, so demos, tests, synthetic data and the
viewer use this head by default. `build_builtin_head(k)` gives subject k
(k = 0 is the default face; every k >= 0 is a different, deterministic person).
Build order, each module using only the ones above it:

1. anatomy: proportions and colours of subject k (metres, anchors of every later step);
2. sdf, skin: signed-distance primitives, and the skin as one smooth field (skull, face,
   jaw, nose, lips, ears, neck; eye openings and the mouth slit carved);
3. grid, decimate, mesh, surface: marching cubes on a warped grid, decimation towards
   anatomical edge lengths, relaxation onto the level set; two eyeball spheres;
4. regions: smooth anatomical region functions shared by the next three;
5. rig: skinning weights, joint regressor, pose correctives;
6. expressions (50 components), landmarks (68-point embedding), appearance (colours);
7. assemble: all of the above as one HeadSpec;
8. registration: subject 0's mesh carried onto subject k's skin, so all subjects share its topology;
9. shape_space (with cache): PCA of registered subjects 1..200, the identity space `builtin:space`
   whose head carries subject 0's rig, kept on disk as plain arrays.

Everything is in metres, FLAME rest pose, face looking +z, y up, subject's left at +x.
"""
from .assemble import build_builtin_head

__all__ = ["build_builtin_head"]

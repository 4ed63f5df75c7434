"""Morph targets stored sparse and quantised (KHR_mesh_quantization) decode, by the glTF specification,
to the dense float offsets they come from: exactly (float) or within half a quantisation step."""
from __future__ import annotations

import numpy as np
import torch
from test_export_numeric import export, gltf_posed, params

from imavatar.export.rig import pose_feature_weights
from imavatar.morphable.head import MorphableHead

HALF_STEP = 0.5 / 32767  # metres: a normalized SHORT offset is q / 32767


def test_sparse_and_quantised_targets_decode_to_the_offsets(tmp_path, head_spec, head_npz):
    plain, side = export(head_npz, tmp_path / "float.glb", "--texture", "vertex", "--no-quantize")
    quant, _ = export(head_npz, tmp_path / "short.glb", "--texture", "vertex")
    head = MorphableHead(head_spec).double()
    dense = (torch.cat([head.expr_dirs, head.pose_dirs], 1) / head.scale).numpy()  # [V, 86, 3] metres
    acc = lambda g, t: g.json["accessors"][t["POSITION"]]  # noqa: E731
    targets = plain.primitive["targets"]
    assert "KHR_mesh_quantization" not in plain.json.get("extensionsRequired", [])
    assert "KHR_mesh_quantization" in quant.json["extensionsRequired"]
    n_sparse = sum("sparse" in acc(plain, t) for t in targets)
    assert 0 < n_sparse < len(targets)  # local expressions are sparse, the smooth correctives are not
    for k, (tp, tq) in enumerate(zip(targets, quant.primitive["targets"])):
        want = dense[:, k]
        got = plain.accessor(tp["POSITION"])
        np.testing.assert_array_equal(got, want.astype(np.float32))  # sparse or dense, exactly the offsets
        a = acc(quant, tq)
        assert a["componentType"] == 5122 and a["normalized"]
        q = quant.accessor(tq["POSITION"])
        assert np.abs(q - want).max() <= HALF_STEP * (1 + 1e-6)
        raw = quant.accessor(tq["POSITION"], raw=True)
        assert a["min"] == raw.min(0).tolist() and a["max"] == raw.max(0).tolist()
        if "sparse" in a:  # the vertices left out are those that round to zero
            listed = np.zeros(len(want), bool)
            listed[np.flatnonzero(raw.any(1))] = True
            assert a["sparse"]["count"] == listed.sum()
            assert (np.abs(want[~listed]) <= HALF_STEP * (1 + 1e-6)).all()
    # posed: the quantised file moves each vertex by at most sum_k |weight_k| half steps more
    expr, pose = params(5)
    names = plain.json["meshes"][0]["extras"]["targetNames"]
    weights = np.concatenate([expr[:sum(n.startswith("expr_") for n in names)], pose_feature_weights(pose)])
    diff = np.abs(gltf_posed(quant, side, expr, pose) - gltf_posed(plain, side, expr, pose)).max()
    assert diff <= np.abs(weights).sum() * HALF_STEP * np.sqrt(3) + 1e-6

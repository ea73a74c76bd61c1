"""Fold a one-variant model's projection into its first layer: `X [M, F] -> A [M, 1, ΣH]` as one MatMul.

The "hidden" layout (`export._hidden`) computes a model's first half as the projection of the feature rows
(every factor's standardisation and PCA, concatenated: `z = X @ proj_w + proj_b`, ΣP columns) followed by each
factor's first layer on its slice of z. With 121 boundary variants that order is the cheap one: the ΣP
projected columns are shared by the 121 first layers. With one variant (a distilled model) it is not: the
distilled factors share one PCA, so ΣP is four times that PCA's width, and the first layers have only ΣH = 96
outputs. Folding gives the same numbers as one product,

    A = X @ W + b,   W[:, H_f] = proj_w[:, P_f] @ w1_f,   b[H_f] = proj_b[P_f] @ w1_f + b1[H_f]

(float64 products of the float32 weights, stored as float32), and the second half (`AG [B, 1, ΣH] -> S`) is
kept node for node. The inputs, outputs and metadata are the model's (its `layout` becomes "folded"), so
`EffortModel` and the scorer run it unchanged: `prepare` costs F x ΣH multiply-adds per row instead of
F x ΣP + ΣP x ΣH (316 x 96 against 316 x 656 + 656 x 96 for the arms' rating model).
"""

from __future__ import annotations

import json

import numpy as np

from livelaban.output.events import FACTORS
from livelaban.train.extras import require


def fold_single_variant(data: bytes) -> bytes:
    """The serialised one-variant "hidden"-layout model `data`, its first half folded into one MatMul (bytes)."""
    onnx = require("onnx")
    nh = onnx.numpy_helper
    model = onnx.load_from_string(data)
    graph = model.graph
    init = {t.name: nh.to_array(t) for t in graph.initializer}
    needed = ["proj_w", "proj_b", "b1"] + [f"{f}_{k}" for f in FACTORS for k in ("plo", "phi", "w1", "ashape")]
    missing = [k for k in needed if k not in init]
    if missing:
        raise ValueError(f"not a 'hidden'-layout model (no {', '.join(missing)}): nothing to fold")
    if any(int(init[f"{f}_ashape"][1]) != 1 for f in FACTORS):
        raise ValueError("the model has boundary variants: only a one-variant (distilled) model is folded")
    proj_w, proj_b = init["proj_w"].astype(np.float64), init["proj_b"].astype(np.float64)
    ws, bs = [], []
    for f in FACTORS:
        lo, hi = int(init[f"{f}_plo"][0]), int(init[f"{f}_phi"][0])
        w1 = init[f"{f}_w1"].astype(np.float64)  # [P_f, H_f]
        ws.append(proj_w[:, lo:hi] @ w1)
        bs.append(proj_b[lo:hi] @ w1)
    weight = np.concatenate(ws, axis=1)
    bias = np.concatenate(bs) + init["b1"].astype(np.float64).reshape(-1)
    n_hidden = weight.shape[1]

    # The second half: every node downstream of AG, in order; the initialisers those nodes read.
    live, second = {"AG"}, []
    for node in graph.node:
        if any(name in live for name in node.input):
            second.append(node)
            live.update(node.output)
    used = {name for node in second for name in node.input}
    helper = onnx.helper
    consts = [nh.from_array(weight.astype(np.float32), "fold_w"), nh.from_array(bias.astype(np.float32), "fold_b"),
              nh.from_array(np.array([0, 1, n_hidden], np.int64), "fold_shape")]
    first = [helper.make_node("MatMul", ["X", "fold_w"], ["fold_a"], name="fold_a"),
             helper.make_node("Add", ["fold_a", "fold_b"], ["fold_ab"], name="fold_ab"),
             helper.make_node("Reshape", ["fold_ab", "fold_shape"], ["A"], name="A")]
    kept = consts + [t for t in graph.initializer if t.name in used]
    new_graph = helper.make_graph(first + second, graph.name, list(graph.input), list(graph.output), kept)
    folded = helper.make_model(new_graph, opset_imports=list(model.opset_import), producer_name=model.producer_name,
                               producer_version=model.producer_version)
    folded.ir_version = model.ir_version
    for entry in model.metadata_props:
        value = json.dumps("folded") if entry.key == "layout" else entry.value
        prop = folded.metadata_props.add()
        prop.key, prop.value = entry.key, value
    onnx.checker.check_model(folded)
    return folded.SerializeToString()

"""Export the Effort ensemble (4 factors x N boundary-variant nets) to ONE ONNX graph.

The graph's input is `X` [B, N, F] float32: for each of B candidate segments, the features of its N
boundary variants (variant k of [s, e] is [s + ds_k, e + de_k], ds-major order), F = the union of the
features any factor selected, in the order of the model's `feature_index`. The output is `S` [B, 4, 3]: for
each factor, the SUM over the N variants of the variant net's three sigmoid outputs.

Each factor g keeps its own columns of X, its standardisation (mean, scale) and PCA projection, fitted once
on the static boundaries and shared by its N variant nets. Standardisation and PCA are linear, so they are
folded into each net's first layer (W1' = diag(1/scale) C W1, b1' = b1 - (mean/scale) C W1); the layouts
differ only in how the factors are laid out in the graph (`LAYOUTS`, measured in bench/bench_effort.py):

- ``branches``: one sub-graph per factor, Gather(X, cols_g) [B, N, D_g] -> [N, B, D_g] -> batched MatMul
  with W1' [N, D_g, H_g] -> Sigmoid -> MatMul W2 [N, H_g, 3] -> Sigmoid -> ReduceSum over N; no padding.
- ``padded``: the factors zero-padded to common D and H and stacked, Gather(X, cols [G, D]) -> [G, N, B, D]
  and one MatMul with W1' [G, N, D, H] (padding is exact: a padded hidden unit has zero outgoing weights).
- ``pca_first``: per-factor branches that project onto the shared PCA first ([B*N, D_g] @ [D_g, P_g]) and
  then run the variant nets on the P_g < D_g components.
- ``union``: one MatMul of X [N, B, F] with W1 [N, F, sum H_g] (zeros where a factor ignores a feature),
  block-diagonal second layer [N, sum H_g, 12].

Two layouts split the graph in two halves with their own inputs, so that a streaming caller runs the first
half once per feature row (each row is read by many segments' variants) and the second on gathered results:

- ``projected`` (format 2): `X` [M, F] -> `Z` [M, sum P] (every factor's standardisation and PCA, one affine
  map), and `ZG` [B, N, sum P] gathered projected rows -> `S` (the variant nets, block-diagonal).
- ``hidden`` (format 3, the default): `X` [M, F] -> `A` [M, N, sum H], every variant net's first-layer
  pre-activation for every row (the projection, then per factor one [P_g, N * H_g] MatMul: a plain 2-D GEMM,
  no zeros), and `AG` [B, N, sum H] (row of variant k of segment b, variant k's slice) -> `S` (sigmoid, the
  block-diagonal second layer, sigmoid, sum over N). Per frame the scorer's gather shrinks from B x N x sum P
  to B x N x sum H floats and the first layer runs as GEMMs instead of N small batched products.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from livelaban import __version__
from livelaban.effort.features import feature_names as all_feature_names
from livelaban.output.events import FACTORS
from livelaban.train.extras import require
from livelaban.train.mlp import MLP, init_mlp

CLASSES = ("indulging", "neutral", "condensing")
FORMAT_V1 = "livelaban-effort-ensemble/1"  # the one-input layouts: X [B, N, F] -> S
FORMAT_V2 = "livelaban-effort-ensemble/2"  # "projected": X [M, F] -> Z [M, P]; ZG [B, N, P] -> S
FORMAT_V3 = "livelaban-effort-ensemble/3"  # "hidden": X [M, F] -> A [M, N, H]; AG [B, N, H] -> S
FORMAT = FORMAT_V3
FORMAT_OF = {"projected": FORMAT_V2, "hidden": FORMAT_V3}  # the rest are FORMAT_V1
LAYOUTS = ("slices", "branches", "padded", "pca_first", "union", "projected", "hidden")
DEFAULT_LAYOUT = "hidden"
OPSET = 17


@dataclass(frozen=True)
class FactorModel:
    """One factor's shared input transform and its N variant nets.

    `columns` [D] index the model's input features; the net input is ((x[columns] - mean) / scale) @ components,
    with `components` [D, P] (the whitened PCA projection); `nets.w1` is [N, P, H].
    """

    columns: np.ndarray
    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray
    nets: MLP

    def __post_init__(self) -> None:
        d = len(self.columns)
        if self.mean.shape != (d,) or self.scale.shape != (d,) or self.components.shape[0] != d:
            raise ValueError(
                f"factor transform shapes disagree: columns {d}, mean {self.mean.shape}, "
                f"scale {self.scale.shape}, components {self.components.shape}"
            )
        if self.nets.n_inputs != self.components.shape[1]:
            raise ValueError(f"nets take {self.nets.n_inputs} inputs, PCA gives {self.components.shape[1]}")

    def folded(self) -> tuple[np.ndarray, np.ndarray]:
        """First layer with standardisation and PCA folded in: (W1' [N, D, H], b1' [N, H])."""
        pre = self.components / self.scale[:, None]  # [D, P]
        w1 = np.einsum("dp,nph->ndh", pre, self.nets.w1)
        b1 = self.nets.b1 - np.einsum("d,ndh->nh", self.mean, w1)
        return w1, b1


def projection(factors: list[FactorModel], n_features: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every factor's standardisation and PCA as one affine map: (W [F, sum P], b [sum P], offsets [G + 1]).

    Columns offsets[g]:offsets[g + 1] of x @ W + b are factor g's net input ((x[cols] - mean) / scale) @ C.
    """
    ps = [fm.components.shape[1] for fm in factors]
    off = np.concatenate([[0], np.cumsum(ps)]).astype(np.int64)
    w = np.zeros((n_features, off[-1]))
    b = np.zeros(off[-1])
    for g, fm in enumerate(factors):
        np.add.at(w, (fm.columns, slice(off[g], off[g + 1])), fm.components / fm.scale[:, None])
        b[off[g] : off[g + 1]] = -(fm.mean / fm.scale) @ fm.components
    return w, b, off


def shift_grid(max_shift: int) -> np.ndarray:
    """Shifts (ds, de) in [-max_shift, max_shift]^2, ds-major: k = (ds + r) * (2r + 1) + (de + r). [N, 2] int."""
    if max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift!r}")
    r = np.arange(-max_shift, max_shift + 1)
    ds, de = np.meshgrid(r, r, indexing="ij")
    return np.stack([ds.ravel(), de.ravel()], axis=1).astype(np.int64)


def numpy_forward(factors: list[FactorModel], x: np.ndarray) -> np.ndarray:
    """Reference forward pass in float64, from the unfolded parameters: X [B, N, F] -> S [B, G, 3]."""
    x = np.asarray(x, dtype=np.float64)
    out = []
    for fm in factors:
        z = ((x[:, :, fm.columns] - fm.mean) / fm.scale) @ fm.components  # [B, N, P]
        zt = np.swapaxes(z, 0, 1)  # [N, B, P]
        h = 1.0 / (1.0 + np.exp(-(zt @ fm.nets.w1 + fm.nets.b1[:, None])))
        y = 1.0 / (1.0 + np.exp(-(h @ fm.nets.w2 + fm.nets.b2[:, None])))
        out.append(y.sum(axis=0))  # [B, 3]
    return np.stack(out, axis=1)


def _check(factors: list[FactorModel], n_features: int, shifts: np.ndarray) -> None:
    if len(factors) != len(FACTORS):
        raise ValueError(f"need one FactorModel per factor {FACTORS}, got {len(factors)}")
    for name, fm in zip(FACTORS, factors):
        if fm.nets.n_nets != len(shifts):
            raise ValueError(f"{name}: {fm.nets.n_nets} variant nets for {len(shifts)} shifts")
        if len(fm.columns) and (fm.columns.min() < 0 or fm.columns.max() >= n_features):
            raise ValueError(f"{name}: columns out of range for {n_features} input features")


def build_ensemble(
    factors: list[FactorModel],
    *,
    feature_names: list[str],
    feature_index: np.ndarray,
    shifts: np.ndarray,
    seed: int,
    rate_hz: float = 30.0,
    accuracy: dict | None = None,
    extra: dict | None = None,
    layout: str = DEFAULT_LAYOUT,
) -> bytes:
    """Serialise the ensemble as one ONNX model (bytes); `feature_names`[i] names input column i.

    `feature_index` holds the columns' indices into `features.feature_names()`; metadata carries it, the
    names, the shifts, the model rate, seed, version, accuracy figures, factors and classes.
    """
    onnx = require("onnx")
    shifts = np.asarray(shifts, dtype=np.int64)
    feature_index = np.asarray(feature_index, dtype=np.int64)
    n_feat = len(feature_names)
    if feature_index.shape != (n_feat,):
        raise ValueError(f"feature_index has shape {feature_index.shape}, names {n_feat}")
    if shifts.ndim != 2 or shifts.shape[1] != 2:
        raise ValueError(f"shifts must be [N, 2], got {shifts.shape}")
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; known: {LAYOUTS}")
    _check(factors, n_feat, shifts)
    g = _Graph(onnx)
    inputs, outputs = _BUILDERS[layout](g, factors, len(shifts), n_feat)
    model = g.model(inputs, outputs)
    meta = {
        "format": FORMAT_OF.get(layout, FORMAT_V1),
        "version": __version__,
        "feature_names": feature_names,
        "feature_index": feature_index.tolist(),
        "shifts": shifts.tolist(),
        "rate_hz": float(rate_hz),
        "seed": int(seed),
        "factors": list(FACTORS),
        "classes": list(CLASSES),
        "layout": layout,
        "accuracy": accuracy or {},
        **(extra or {}),
    }
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, json.dumps(value)
    onnx.checker.check_model(model)
    return model.SerializeToString()


Spec = list[tuple[str, list]]  # (tensor name, dims) of a graph's inputs or outputs


class _Graph:
    """The nodes and initialisers of the graph being built, in the order they are added (the bytes follow it)."""

    def __init__(self, onnx) -> None:
        self.onnx = onnx
        self.nodes: list = []
        self.inits: list = []
        self.axis1 = self.const("axis1", np.array([1]), np.int64)

    def const(self, name: str, arr: np.ndarray, dtype=np.float32) -> str:
        self.inits.append(self.onnx.numpy_helper.from_array(np.ascontiguousarray(arr, dtype=dtype), name))
        return name

    def node(self, op: str, inputs: list[str], out: str, **attrs) -> str:
        self.nodes.append(self.onnx.helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def layer(self, x: str, w: np.ndarray, b: np.ndarray, prefix: str, k: int, out: str) -> str:
        """sigmoid(x @ w + b), its tensors named `{prefix}w{k}`, `{prefix}a{k}`, `{prefix}b{k}`, `{prefix}a{k}b`."""
        a = self.node("MatMul", [x, self.const(f"{prefix}w{k}", w)], f"{prefix}a{k}")
        return self.node("Sigmoid", [self.node("Add", [a, self.const(f"{prefix}b{k}", b)], f"{prefix}a{k}b")], out)

    def sum_variants(self, y: str, n_factors: int) -> str:
        """S [B, G, 3] from y [N, B, 3 G]: the sum over the N variants."""
        s = self.node("ReduceSum", [y, self.const("ax0", np.array([0]), np.int64)], "s", keepdims=0)  # [B, 3 G]
        return self.node("Reshape", [s, self.const("shape_out", np.array([0, n_factors, 3]), np.int64)], "S")

    def variant_nets(self, name: str, xg: str, w1: np.ndarray, b1: np.ndarray, fm: FactorModel) -> str:
        """A factor's N nets on its inputs xg [B, N, D]: sigmoid layers, summed over N, as [B, 1, 3]."""
        xt = self.node("Transpose", [xg], f"{name}_xt", perm=[1, 0, 2])  # [N, B, D]
        h = self.layer(xt, w1, b1[:, None, :], f"{name}_", 1, f"{name}_h")
        y = self.layer(h, fm.nets.w2, fm.nets.b2[:, None, :], f"{name}_", 2, f"{name}_y")
        s = self.node("ReduceSum", [y, self.const(f"{name}_ax0", np.array([0]), np.int64)], f"{name}_s", keepdims=0)
        return self.node("Unsqueeze", [s, self.axis1], f"{name}_su")

    def model(self, inputs: Spec, outputs: Spec):
        helper, tp = self.onnx.helper, self.onnx.TensorProto.FLOAT
        graph = helper.make_graph(
            self.nodes, "livelaban_effort", [helper.make_tensor_value_info(n, tp, d) for n, d in inputs],
            [helper.make_tensor_value_info(n, tp, d) for n, d in outputs], initializer=self.inits,
        )
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="livelaban")
        model.ir_version = 8
        return model


def _one_input(n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    return [("X", ["B", n_var, n_feat])], [("S", ["B", len(FACTORS), 3])]


def _second_layer(factors: list[FactorModel], n_var: int, hoff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The block-diagonal second layer of all factors: W2 [N, sum H, 3 G], b2 [N, 1, 3 G]."""
    w2 = np.zeros((n_var, hoff[-1], 3 * len(factors)))
    b2 = np.zeros((n_var, 1, 3 * len(factors)))
    for i, fm in enumerate(factors):
        w2[:, hoff[i] : hoff[i + 1], 3 * i : 3 * i + 3] = fm.nets.w2
        b2[:, 0, 3 * i : 3 * i + 3] = fm.nets.b2
    return w2, b2


def _hidden_offsets(factors: list[FactorModel]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum([fm.nets.n_hidden for fm in factors])])


def _slices(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    parts = []
    for name, fm in zip(FACTORS, factors):
        lo, hi = int(fm.columns.min()), int(fm.columns.max()) + 1
        fw1, b1 = fm.folded()
        w1 = np.zeros((n_var, hi - lo, fw1.shape[2]))
        np.add.at(w1, (slice(None), fm.columns - lo), fw1)
        xg = g.node(
            "Slice",
            ["X", g.const(f"{name}_lo", np.array([lo]), np.int64), g.const(f"{name}_hi", np.array([hi]), np.int64),
             g.const(f"{name}_ax", np.array([2]), np.int64)],
            f"{name}_x",
        )
        parts.append(g.variant_nets(name, xg, w1, b1, fm))
    g.nodes.append(g.onnx.helper.make_node("Concat", parts, ["S"], name="S", axis=1))
    return _one_input(n_var, n_feat)


def _branches(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int, *, pca_first: bool = False):
    parts = []
    for name, fm in zip(FACTORS, factors):
        xg = g.node("Gather", ["X", g.const(f"{name}_cols", fm.columns, np.int64)], f"{name}_x", axis=2)
        if pca_first:
            pre = fm.components / fm.scale[:, None]  # [D, P]
            shift = -(fm.mean / fm.scale) @ fm.components
            zp = g.node("MatMul", [xg, g.const(f"{name}_pca", pre)], f"{name}_zp")
            xg = g.node("Add", [zp, g.const(f"{name}_pcab", shift)], f"{name}_z")
            w1, b1 = fm.nets.w1, fm.nets.b1
        else:
            w1, b1 = fm.folded()
        parts.append(g.variant_nets(name, xg, w1, b1, fm))
    g.nodes.append(g.onnx.helper.make_node("Concat", parts, ["S"], name="S", axis=1))
    return _one_input(n_var, n_feat)


def _pca_first(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    return _branches(g, factors, n_var, n_feat, pca_first=True)


def _padded(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    d_max = max(len(fm.columns) for fm in factors)
    h_max = max(fm.nets.n_hidden for fm in factors)
    n_g = len(factors)
    cols = np.zeros((n_g, d_max), np.int64)
    w1 = np.zeros((n_g, n_var, d_max, h_max))
    b1 = np.zeros((n_g, n_var, 1, h_max))
    w2 = np.zeros((n_g, n_var, h_max, 3))
    b2 = np.zeros((n_g, n_var, 1, 3))
    for i, fm in enumerate(factors):
        d, hh = len(fm.columns), fm.nets.n_hidden
        fw1, fb1 = fm.folded()
        cols[i, :d] = fm.columns
        w1[i, :, :d, :hh] = fw1
        b1[i, :, 0, :hh] = fb1
        w2[i, :, :hh] = fm.nets.w2
        b2[i, :, 0] = fm.nets.b2
    xg = g.node("Gather", ["X", g.const("cols", cols, np.int64)], "xg", axis=2)  # [B, N, G, D]
    xt = g.node("Transpose", [xg], "xt", perm=[2, 1, 0, 3])  # [G, N, B, D]
    y = g.layer(g.layer(xt, w1, b1, "", 1, "h"), w2, b2, "", 2, "y")
    s = g.node("ReduceSum", [y, g.axis1], "s", keepdims=0)  # [G, B, 3]
    g.node("Transpose", [s], "S", perm=[1, 0, 2])
    return _one_input(n_var, n_feat)


def _projected(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    # X [M, F] -> Z [M, sum P]: the feature rows projected once (standardisation and PCA of every factor).
    pw, pb, poff = projection(factors, n_feat)
    g.node("Add", [g.node("MatMul", ["X", g.const("proj_w", pw)], "zp"), g.const("proj_b", pb)], "Z")
    # ZG [B, N, sum P] (gathered projected rows) -> S [B, 4, 3]: the variant nets only, as one MatMul with
    # a block-diagonal W1 [N, sum P, sum H] (a per-factor Slice of ZG's last axis costs more than the zeros).
    hoff = _hidden_offsets(factors)
    w1 = np.zeros((n_var, poff[-1], hoff[-1]))
    b1 = np.zeros((n_var, 1, hoff[-1]))
    for i, fm in enumerate(factors):
        w1[:, poff[i] : poff[i + 1], hoff[i] : hoff[i + 1]] = fm.nets.w1
        b1[:, 0, hoff[i] : hoff[i + 1]] = fm.nets.b1
    w2, b2 = _second_layer(factors, n_var, hoff)
    zt = g.node("Transpose", ["ZG"], "zgt", perm=[1, 0, 2])  # [N, B, sum P]
    g.sum_variants(g.layer(g.layer(zt, w1, b1, "", 1, "h"), w2, b2, "", 2, "y"), len(factors))
    n_proj = int(poff[-1])
    return ([("X", ["M", n_feat]), ("ZG", ["B", n_var, n_proj])],
            [("Z", ["M", n_proj]), ("S", ["B", len(factors), 3])])  # fmt: skip


def _hidden(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    # X [M, F] -> A [M, N, sum H]: the projection, then each factor's first layer for all N variants at once.
    pw, pb, poff = projection(factors, n_feat)
    z = g.node("Add", [g.node("MatMul", ["X", g.const("proj_w", pw)], "zp"), g.const("proj_b", pb)], "z")
    hoff = _hidden_offsets(factors)
    parts = []
    for i, (name, fm) in enumerate(zip(FACTORS, factors)):
        zf = g.node("Slice", [z, g.const(f"{name}_plo", np.array([poff[i]]), np.int64),
                              g.const(f"{name}_phi", np.array([poff[i + 1]]), np.int64), g.axis1], f"{name}_z")
        hs = fm.nets.n_hidden
        w = np.transpose(fm.nets.w1, (1, 0, 2)).reshape(fm.nets.n_inputs, n_var * hs)  # [P, N * H]
        a = g.node("MatMul", [zf, g.const(f"{name}_w1", w)], f"{name}_a")
        parts.append(g.node("Reshape", [a, g.const(f"{name}_ashape", np.array([0, n_var, hs]), np.int64)],
                            f"{name}_a3"))
    b1 = np.concatenate([fm.nets.b1 for fm in factors], axis=1)  # [N, sum H]
    cat = g.node("Concat", parts, "a_cat", axis=2) if len(parts) > 1 else parts[0]
    g.node("Add", [cat, g.const("b1", b1)], "A")
    # AG [B, N, sum H] -> S [B, 4, 3]: sigmoid, the block-diagonal second layer, sigmoid, sum over N.
    w2, b2 = _second_layer(factors, n_var, hoff)
    h = g.node("Transpose", [g.node("Sigmoid", ["AG"], "h")], "ht", perm=[1, 0, 2])  # [N, B, sum H]
    g.sum_variants(g.layer(h, w2, b2, "", 2, "y"), len(factors))
    n_hid = int(hoff[-1])
    return ([("X", ["M", n_feat]), ("AG", ["B", n_var, n_hid])],
            [("A", ["M", n_var, n_hid]), ("S", ["B", len(factors), 3])])  # fmt: skip


def _union(g: _Graph, factors: list[FactorModel], n_var: int, n_feat: int) -> tuple[Spec, Spec]:
    off = _hidden_offsets(factors)
    w1 = np.zeros((n_var, n_feat, off[-1]))
    b1 = np.zeros((n_var, 1, off[-1]))
    for i, fm in enumerate(factors):
        fw1, fb1 = fm.folded()
        np.add.at(w1, (slice(None), fm.columns, slice(off[i], off[i + 1])), fw1)
        b1[:, 0, off[i] : off[i + 1]] = fb1
    w2, b2 = _second_layer(factors, n_var, off)
    xt = g.node("Transpose", ["X"], "xt", perm=[1, 0, 2])  # [N, B, F]
    g.sum_variants(g.layer(g.layer(xt, w1, b1, "", 1, "h"), w2, b2, "", 2, "y"), len(factors))
    return _one_input(n_var, n_feat)


_BUILDERS = {"slices": _slices, "branches": _branches, "padded": _padded, "pca_first": _pca_first, "union": _union,
             "projected": _projected, "hidden": _hidden}  # fmt: skip


def tiny_factors(n_features: int, *, n_variants: int = 121, seed: int = 0) -> list[FactorModel]:
    """Small random factor models over `n_features` input columns (a fixture for tests of the runtime)."""
    r = int(round((np.sqrt(n_variants) - 1) / 2))
    if (2 * r + 1) ** 2 != n_variants:
        raise ValueError(f"n_variants must be (2r+1)^2 (1, 9, 25, ..., 121), got {n_variants!r}")
    if n_features < 1:
        raise ValueError(f"n_features must be >= 1, got {n_features!r}")
    rng = np.random.default_rng(seed)
    out = []
    for g in range(len(FACTORS)):
        d = int(rng.integers(1, n_features + 1))
        p = int(rng.integers(1, d + 1))
        cols = np.sort(rng.choice(n_features, size=d, replace=False)).astype(np.int64)
        nets = init_mlp(n_variants, p, 3, seed=seed * 10 + g)
        nets = MLP(nets.w1, rng.normal(0, 0.5, nets.b1.shape), nets.w2, rng.normal(0, 0.5, nets.b2.shape))
        out.append(
            FactorModel(cols, rng.normal(0, 1, d), rng.uniform(0.5, 2.0, d), rng.normal(0, 1 / np.sqrt(d), (d, p)), nets)
        )
    return out


def tiny_ensemble(n_features: int, *, n_variants: int = 121, seed: int = 0, layout: str = DEFAULT_LAYOUT) -> bytes:
    """A TINY random ensemble over a seeded choice of `n_features` real feature names (a test fixture).

    Its `feature_index` is a sorted random subset of `livelaban.effort.features.feature_names()`, so it loads in
    `EffortModel` like the shipped model; shifts are the grid [-r, r]^2 with (2r+1)^2 = `n_variants`.
    """
    names = all_feature_names()
    if n_features > len(names):
        raise ValueError(f"n_features {n_features} > {len(names)} features")
    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(len(names), size=n_features, replace=False)).astype(np.int64)
    factors = tiny_factors(n_features, n_variants=n_variants, seed=seed)
    r = int(round((np.sqrt(n_variants) - 1) / 2))
    return build_ensemble(
        factors,
        feature_names=[names[i] for i in index],
        feature_index=index,
        shifts=shift_grid(r),
        seed=seed,
        extra={"tiny": True},
        layout=layout,
    )

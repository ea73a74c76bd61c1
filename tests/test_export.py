import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from livelaban.train.export import (
    LAYOUTS,
    FactorModel,
    build_ensemble,
    numpy_forward,
    projection,
    shift_grid,
    tiny_factors,
)
from livelaban.train.mlp import init_mlp


def _session(data: bytes):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.log_severity_level = 3
    return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])


def _run(data: bytes, x: np.ndarray) -> np.ndarray:
    """S of a graph of any layout for X [B, N, F]; the two-half layouts' halves chained."""
    sess = _session(data)
    if len(sess.get_inputs()) == 1:
        return sess.run(["S"], {"X": x})[0]
    b, n, f = x.shape
    first = sess.get_outputs()[0]
    k = first.shape[-1]
    second = "ZG" if first.name == "Z" else "AG"
    a = sess.run([first.name], {"X": x.reshape(-1, f), second: np.zeros((0, n, k), np.float32)})[0]
    if first.name == "A":  # [B * N, N, K]: variant j of segment b reads slice j of its own row
        a = a.reshape(b, n, n, k)[:, np.arange(n), np.arange(n)]
    return sess.run(["S"], {second: a.reshape(b, n, k), "X": np.zeros((0, f), np.float32)})[0]


def _build(factors, n_feat, shifts, layout):
    names = [f"feat{i}" for i in range(n_feat)]
    return build_ensemble(
        factors, feature_names=names, feature_index=np.arange(n_feat) * 2, shifts=shifts, seed=3, layout=layout
    )


def test_shift_grid_is_ds_major():
    g = shift_grid(5)
    assert g.shape == (121, 2)
    for ds in range(-5, 6):
        for de in range(-5, 6):
            assert tuple(g[(ds + 5) * 11 + (de + 5)]) == (ds, de)
    assert shift_grid(0).tolist() == [[0, 0]]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_onnx_graph_equals_numpy_forward(layout):
    n_feat = 37
    factors = tiny_factors(n_feat, n_variants=25, seed=11)
    data = _build(factors, n_feat, shift_grid(2), layout)
    x = np.random.default_rng(0).normal(size=(13, 25, n_feat)).astype(np.float32)
    got = _run(data, x)
    want = numpy_forward(factors, x)
    assert got.shape == (13, 4, 3) and got.dtype == np.float32
    # a sum of 25 sigmoids: 1e-5 per net
    np.testing.assert_allclose(got, want, atol=25 * 1e-5, rtol=0)
    assert np.all((want > 0) & (want < 25))


@pytest.mark.parametrize("layout", ["union", "projected", "hidden"])
def test_realistic_sizes_equal_numpy_to_1e5_per_net(layout):
    rng = np.random.default_rng(5)
    n_feat = 120
    factors = []
    for g, (d, p, h) in enumerate([(40, 20, 8), (30, 12, 6), (35, 18, 9), (25, 12, 5)]):
        cols = np.sort(rng.choice(n_feat, d, replace=False))
        nets = init_mlp(121, p, h, seed=g)
        comp = rng.normal(size=(d, p)) / np.sqrt(d)
        factors.append(FactorModel(cols, rng.normal(size=d) * 3, rng.uniform(0.2, 5, d), comp, nets))
    data = _build(factors, n_feat, shift_grid(5), layout)
    mean = np.concatenate([f.mean for f in factors])
    x = (rng.normal(size=(81, 121, n_feat)) * 2 + mean.mean()).astype(np.float32)
    got = _run(data, x) / 121
    want = numpy_forward(factors, x) / 121
    assert np.abs(got - want).max() < 1e-5


def test_folding_equals_the_unfolded_transform():
    (fm, *_rest) = tiny_factors(9, n_variants=9, seed=2)
    x = np.random.default_rng(1).normal(size=(6, 9))
    w1, b1 = fm.folded()
    z = ((x[:, fm.columns] - fm.mean) / fm.scale) @ fm.components
    a_unfolded = z @ fm.nets.w1 + fm.nets.b1[:, None]
    a_folded = x[:, fm.columns] @ w1 + b1[:, None]
    np.testing.assert_allclose(a_folded, a_unfolded, atol=1e-12)


def test_projection_is_every_factors_transform_side_by_side():
    factors = tiny_factors(11, n_variants=9, seed=6)
    w, b, off = projection(factors, 11)
    x = np.random.default_rng(2).normal(size=(5, 11))
    assert w.shape == (11, off[-1]) and off[-1] == sum(f.components.shape[1] for f in factors)
    for g, fm in enumerate(factors):
        want = ((x[:, fm.columns] - fm.mean) / fm.scale) @ fm.components
        np.testing.assert_allclose((x @ w + b)[:, off[g] : off[g + 1]], want, atol=1e-12)
    # the graph's Z output is that map, for any number of rows (zero included)
    sess = _session(_build(factors, 11, shift_grid(1), "projected"))
    for m in (0, 1, 5):
        xs = x[:m].astype(np.float32)
        z = sess.run(["Z"], {"X": xs, "ZG": np.zeros((0, 9, off[-1]), np.float32)})[0]
        assert z.shape == (m, off[-1])
        np.testing.assert_allclose(z, xs @ w + b, atol=1e-5)


def test_metadata_travels_with_the_graph():
    factors = tiny_factors(5, n_variants=9, seed=4)
    data = _build(factors, 5, shift_grid(1), "union")
    model = onnx.load_from_string(data)
    meta = {p.key: json.loads(p.value) for p in model.metadata_props}
    assert meta["feature_names"] == [f"feat{i}" for i in range(5)]
    assert meta["feature_index"] == [0, 2, 4, 6, 8]
    assert meta["shifts"] == shift_grid(1).tolist()
    assert meta["rate_hz"] == 30.0 and meta["seed"] == 3
    assert meta["factors"] == ["space", "time", "weight", "flow"]
    assert meta["classes"] == ["indulging", "neutral", "condensing"]
    assert {"version", "format", "accuracy", "layout"} <= set(meta)
    assert meta["format"] == "livelaban-effort-ensemble/1" and meta["layout"] == "union"
    sess = _session(data)
    assert sess.get_inputs()[0].shape == ["B", 9, 5]
    proj = onnx.load_from_string(_build(factors, 5, shift_grid(1), "projected"))
    pmeta = {p.key: json.loads(p.value) for p in proj.metadata_props}
    assert pmeta["format"] == "livelaban-effort-ensemble/2" and pmeta["layout"] == "projected"
    assert {k: v for k, v in pmeta.items() if k not in ("format", "layout")} == {
        k: v for k, v in meta.items() if k not in ("format", "layout")}
    p = sum(f.components.shape[1] for f in factors)
    sess = _session(proj.SerializeToString())
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("X", ["M", 5]), ("ZG", ["B", 9, p])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [("Z", ["M", p]), ("S", ["B", 4, 3])]
    hid = onnx.load_from_string(_build(factors, 5, shift_grid(1), "hidden"))
    hmeta = {p.key: json.loads(p.value) for p in hid.metadata_props}
    assert hmeta["format"] == "livelaban-effort-ensemble/3" and hmeta["layout"] == "hidden"
    h = sum(f.nets.n_hidden for f in factors)
    sess = _session(hid.SerializeToString())
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("X", ["M", 5]), ("AG", ["B", 9, h])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [("A", ["M", 9, h]), ("S", ["B", 4, 3])]


def test_bad_ensembles_are_refused():
    factors = tiny_factors(5, n_variants=9, seed=4)
    with pytest.raises(ValueError, match="variant nets for 25 shifts"):
        _build(factors, 5, shift_grid(2), "union")
    with pytest.raises(ValueError, match="columns out of range"):
        _build(factors, 2, shift_grid(1), "union")
    with pytest.raises(ValueError, match="unknown layout"):
        _build(factors, 5, shift_grid(1), "bogus")
    with pytest.raises(ValueError, match=r"\(2r\+1\)\^2"):
        tiny_factors(5, n_variants=10)

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from livelaban.effort.features import feature_names
from livelaban.effort.model import EffortModel
from livelaban.errors import ModelError
from livelaban.train.export import (
    build_ensemble,
    numpy_forward,
    shift_grid,
    tiny_ensemble,
    tiny_factors,
)


def test_tiny_ensemble_rates_like_the_numpy_reference():
    model = EffortModel.from_bytes(tiny_ensemble(12, n_variants=9, seed=5))
    assert model.n_variants == 9 and model.shifts.shape == (9, 2) and model.rate_hz == 30.0
    assert model.feature_names == [feature_names()[i] for i in model.feature_index]
    assert np.all(np.diff(model.feature_index) > 0)
    x = np.random.default_rng(0).normal(size=(81, 9, 12)).astype(np.float32)
    got = model.rate(x)
    assert got.shape == (81, 4, 3) and got.dtype == np.float32
    want = numpy_forward(tiny_factors(12, n_variants=9, seed=5), x)
    assert np.abs(got - want).max() < 9 * 1e-5


def test_full_variant_grid_and_threads():
    model = EffortModel.from_bytes(tiny_ensemble(20, seed=1), threads=2)
    assert model.n_variants == 121
    assert tuple(model.shifts[(2 + 5) * 11 + (-3 + 5)]) == (2, -3)
    assert model.rate(np.zeros((3, 121, 20), np.float32)).shape == (3, 4, 3)
    assert "121 variants" in repr(model)


def test_shipped_model_loads_and_fits_the_features():
    model = EffortModel.load()
    names = feature_names()
    assert model.feature_names == [names[i] for i in model.feature_index]
    assert model.n_variants == 121 and model.rate_hz == 30.0 and model.meta["seed"] == 0
    assert not model.meta.get("quick", False)
    assert Path(__file__).resolve().parents[1].joinpath("livelaban/models/effort.onnx").stat().st_size < 5e6
    x = np.zeros((2, 121, len(model.feature_index)), np.float32)
    out = model.rate(x)
    assert np.all((out >= 0) & (out <= 121))


def test_rate_refuses_wrong_input():
    model = EffortModel.from_bytes(tiny_ensemble(4, n_variants=9, seed=2))
    with pytest.raises(ModelError, match=r"float32 \[B, 9, 4\], got float64"):
        model.rate(np.zeros((1, 9, 4)))
    with pytest.raises(ModelError, match=r"got float32 \(1, 9, 5\)"):
        model.rate(np.zeros((1, 9, 5), np.float32))


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(ModelError, match="cannot read model .*nope.onnx"):
        EffortModel.load(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07garbage" * 10)
    with pytest.raises(ModelError, match="bad.onnx: not a loadable ONNX model"):
        EffortModel.load(bad)
    good = tiny_ensemble(4, n_variants=9, seed=2)
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(ModelError, match="cut.onnx"):
        EffortModel.load(cut)
    with pytest.raises(ModelError, match="threads must be"):
        EffortModel.from_bytes(good, threads=0)


def _plain_graph(input_name="X", n_var=9, n_feat=4, meta=None) -> bytes:
    x = helper.make_tensor_value_info(input_name, TensorProto.FLOAT, ["B", n_var, n_feat])
    s = helper.make_tensor_value_info("S", TensorProto.FLOAT, ["B", 4, 3])
    nodes = [
        helper.make_node("ReduceSum", [input_name, "ax"], ["r"], keepdims=0),
        helper.make_node("Slice", ["r", "lo", "hi", "ax2"], ["r12"]),
        helper.make_node("Reshape", ["r12", "shape"], ["S"]),
    ]
    inits = [
        helper.make_tensor("ax", TensorProto.INT64, [1], [1]),
        helper.make_tensor("lo", TensorProto.INT64, [1], [0]),
        helper.make_tensor("hi", TensorProto.INT64, [1], [min(n_feat, 12)]),
        helper.make_tensor("ax2", TensorProto.INT64, [1], [1]),
        helper.make_tensor("shape", TensorProto.INT64, [3], [0, 4, 3]),
    ]
    model = helper.make_model(helper.make_graph(nodes, "g", [x], [s], inits), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        e = model.metadata_props.add()
        e.key, e.value = k, json.dumps(v)
    return model.SerializeToString()


def _meta(**over):
    names = feature_names()
    meta = {
        "format": "livelaban-effort-ensemble/1", "version": "0.1.0", "feature_names": list(names[:12]),
        "feature_index": list(range(12)), "shifts": shift_grid(1).tolist(), "rate_hz": 30.0, "seed": 0,
        "factors": ["space", "time", "weight", "flow"], "classes": ["indulging", "neutral", "condensing"],
    }
    meta.update(over)
    return meta


def test_a_plain_graph_of_the_right_shape_loads():
    model = EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta()))
    assert model.rate(np.ones((2, 9, 12), np.float32)).shape == (2, 4, 3)


def test_metadata_missing_or_mismatched():
    with pytest.raises(ModelError, match=r"metadata lacks \['format'"):
        EffortModel.from_bytes(_plain_graph(n_feat=12))
    with pytest.raises(ModelError, match="inputs .*expected one float X"):
        EffortModel.from_bytes(_plain_graph("features", n_feat=12, meta=_meta()))
    with pytest.raises(ModelError, match=r"expected one float X \[B, 9, 12\]"):
        EffortModel.from_bytes(_plain_graph(n_feat=11, meta=_meta()))
    renamed = list(feature_names()[:12])
    renamed[3] = "wrist.bogus.even.mean"
    with pytest.raises(ModelError, match="input column 3 is feature 'wrist.bogus.even.mean'"):
        EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta(feature_names=renamed)))
    with pytest.raises(ModelError, match="feature_index outside"):
        EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta(feature_index=[10**6] * 12)))
    with pytest.raises(ModelError, match="factors"):
        EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta(factors=["a", "b", "c", "d"])))
    data = onnx.load_from_string(_plain_graph(n_feat=12, meta=_meta()))
    data.metadata_props[0].value = "{not json"
    with pytest.raises(ModelError, match="is not JSON"):
        EffortModel.from_bytes(data.SerializeToString())


def test_an_ensemble_built_for_other_features_is_refused():
    factors = tiny_factors(3, n_variants=9, seed=0)
    data = build_ensemble(
        factors, feature_names=["a", "b", "c"], feature_index=np.arange(3), shifts=shift_grid(1), seed=0
    )
    with pytest.raises(ModelError, match="input column 0 is feature 'a' in the model"):
        EffortModel.from_bytes(data)


def test_prepare_then_rate_prepared_equals_rate_and_the_numpy_reference():
    model = EffortModel.from_bytes(tiny_ensemble(12, n_variants=9, seed=5))
    factors = tiny_factors(12, n_variants=9, seed=5)
    assert model.format == "livelaban-effort-ensemble/3" and model.meta["layout"] == "hidden"
    assert model.per_variant and model.n_prepared == model.n_hidden == sum(f.nets.n_hidden for f in factors)
    x = np.random.default_rng(3).normal(size=(17, 9, 12)).astype(np.float32)
    a = model.prepare(x.reshape(-1, 12))
    assert a.shape == (17 * 9, 9, model.n_hidden) and a.dtype == np.float32
    # row (b, k) for variant net j: the first layer of net j, so slice j of row (b, j) is what variant j needs
    want = np.concatenate([
        np.einsum("mp,jph->mjh", (((x[..., f.columns] - f.mean) / f.scale) @ f.components).reshape(-1, f.components.shape[1]),
                  f.nets.w1) + f.nets.b1[None] for f in factors], axis=-1)
    np.testing.assert_allclose(a, want, atol=1e-4)
    got = model.rate_prepared(a.reshape(17, 9, 9, -1)[:, np.arange(9), np.arange(9)])
    np.testing.assert_array_equal(got, model.rate(x))
    assert np.abs(got - numpy_forward(factors, x)).max() < 9 * 1e-5
    assert model.prepare(np.zeros((0, 12), np.float32)).shape == (0, 9, model.n_hidden)
    with pytest.raises(ModelError, match=r"prepare\(\) wants float32 \[M, 12\], got float64"):
        model.prepare(np.zeros((3, 12)))
    with pytest.raises(ModelError, match=rf"rate_prepared\(\) wants float32 \[B, 9, {model.n_hidden}\]"):
        model.rate_prepared(np.zeros((2, 9, model.n_hidden + 1), np.float32))


def test_prepare_into_a_given_array_writes_the_same_values_there():
    model = EffortModel.from_bytes(tiny_ensemble(12, n_variants=9, seed=5))
    rows = np.random.default_rng(8).normal(size=(7, 12)).astype(np.float32)
    cache = np.full((3, 7, 9, model.n_hidden), np.nan, np.float32)
    got = model.prepare(rows, out=cache[1])
    assert got is cache[1] or np.shares_memory(got, cache)
    np.testing.assert_array_equal(cache[1], model.prepare(rows))
    assert np.isnan(cache[0]).all() and np.isnan(cache[2]).all()  # nothing written beside it
    with pytest.raises(ModelError, match=r"prepare\(out=\) wants a C-contiguous float32 \[7, 9, "):
        model.prepare(rows, out=np.zeros((7, 9, model.n_hidden + 1), np.float32))
    with pytest.raises(ModelError, match="C-contiguous float32"):
        model.prepare(rows, out=cache[:, 0])  # a strided view


def test_format_2_files_still_load_with_shared_projected_rows():
    names = [feature_names()[i] for i in range(12)]
    factors = tiny_factors(12, n_variants=9, seed=5)
    old = EffortModel.from_bytes(build_ensemble(factors, feature_names=names, feature_index=np.arange(12),
                                                shifts=shift_grid(1), seed=5, layout="projected"))
    assert old.format == "livelaban-effort-ensemble/2" and not old.per_variant
    assert old.n_prepared == sum(f.components.shape[1] for f in factors) and old.n_hidden is None
    x = np.random.default_rng(3).normal(size=(17, 9, 12)).astype(np.float32)
    z = old.prepare(x.reshape(-1, 12))
    assert z.shape == (17 * 9, old.n_prepared)
    np.testing.assert_array_equal(old.rate_prepared(z.reshape(17, 9, -1)), old.rate(x))
    new = EffortModel.from_bytes(build_ensemble(factors, feature_names=names, feature_index=np.arange(12),
                                                shifts=shift_grid(1), seed=5))
    np.testing.assert_allclose(new.rate(x), old.rate(x), atol=9 * 1e-5)


def test_format_1_files_still_load_with_an_identity_projection():
    data = build_ensemble(tiny_factors(12, n_variants=9, seed=5), feature_names=[feature_names()[i] for i in range(12)],
                          feature_index=np.arange(12), shifts=shift_grid(1), seed=5, layout="union")
    old = EffortModel.from_bytes(data)
    assert old.format == "livelaban-effort-ensemble/1" and old.n_prepared == 12 and not old.per_variant
    x = np.random.default_rng(4).normal(size=(5, 9, 12)).astype(np.float32)
    np.testing.assert_array_equal(old.prepare(x[0]), x[0])
    np.testing.assert_array_equal(old.rate_prepared(x), old.rate(x))
    new = EffortModel.from_bytes(build_ensemble(
        tiny_factors(12, n_variants=9, seed=5), feature_names=[feature_names()[i] for i in range(12)],
        feature_index=np.arange(12), shifts=shift_grid(1), seed=5))
    np.testing.assert_allclose(new.rate(x), old.rate(x), atol=9 * 1e-5)


def test_unknown_format_or_a_format_2_file_of_the_wrong_shape_is_refused():
    with pytest.raises(ModelError, match=r"format 'livelaban-effort-ensemble/9' is not one of"):
        EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta(format="livelaban-effort-ensemble/9")))
    with pytest.raises(ModelError, match=r"expected X \[M, 12\] -> Z \[M, K\]"):
        EffortModel.from_bytes(_plain_graph(n_feat=12, meta=_meta(format="livelaban-effort-ensemble/2")))

import numpy as np
import pytest

from livelaban.train.mlp import (
    MLP,
    accuracy,
    balanced_weights,
    fit_mlp,
    init_mlp,
    loss_and_grad,
    one_hot,
)
from livelaban.train.saliency import ranked_saliency, ruck_saliency, standardise


def _three_class(seed: int, m: int = 600, d: int = 30, informative=(0, 3, 7)):
    """Labels from a linear score of a few columns cut at two thresholds; the other columns are noise."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, d))
    score = x[:, informative[0]] + 0.8 * x[:, informative[1]] - 0.6 * x[:, informative[2]]
    return x, np.digitize(score, [-0.7, 0.7])


def test_learns_a_separable_problem():
    x, y = _three_class(0)
    net = fit_mlp(x[:400], one_hot(y[:400]), n_hidden=8, seed=0)
    assert accuracy(net, x[:400], y[:400])[0] > 0.97
    assert accuracy(net, x[400:], y[400:])[0] > 0.85  # generalises, far above the 1/3 chance


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    x, y, sw = rng.normal(size=(20, 4)), one_hot(rng.integers(0, 3, 20)), rng.uniform(0.5, 2, 20)
    net = init_mlp(2, 4, 3, seed=2)
    net = MLP(net.w1, rng.normal(size=net.b1.shape), net.w2, rng.normal(size=net.b2.shape))
    loss, grad = loss_and_grad(net, x, y, l2=0.1, sample_weight=sw)
    eps = 1e-6
    for field in ("w1", "b1", "w2", "b2"):
        p = getattr(net, field)
        num = np.zeros_like(p)
        for i in np.ndindex(p.shape):
            hi, lo = p.copy(), p.copy()
            hi[i] += eps
            lo[i] -= eps
            f_hi = loss_and_grad(MLP(**{**net.__dict__, field: hi}), x, y, l2=0.1, sample_weight=sw)[0].sum()
            f_lo = loss_and_grad(MLP(**{**net.__dict__, field: lo}), x, y, l2=0.1, sample_weight=sw)[0].sum()
            num[i] = (f_hi - f_lo) / (2 * eps)
        np.testing.assert_allclose(getattr(grad, field), num, rtol=1e-5, atol=1e-9)


def test_batched_training_converges_every_net():
    # The stacked losses are independent; one L-BFGS run over their sum must bring each net to a
    # stationary point of its own loss and fit its own (shifted) inputs.
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(3, 80, 5))
    labels = np.digitize(xs[..., 0] + xs[..., 1], [-0.5, 0.5])
    ys = one_hot(labels.ravel()).reshape(3, 80, 3)
    batch = fit_mlp(xs, ys, n_hidden=4, seed=4, l2=1e-2, max_iter=3000)
    _, grad = loss_and_grad(batch, xs, ys, l2=1e-2)
    for k in range(3):
        gnorm = max(np.abs(getattr(grad, f)[k]).max() for f in ("w1", "b1", "w2", "b2"))
        assert gnorm < 1e-4
    assert np.all(accuracy(batch, xs, labels) > 0.9)


def test_training_is_seeded():
    x, y = _three_class(5, m=200)
    a = fit_mlp(x, one_hot(y), n_hidden=5, seed=7)
    b = fit_mlp(x, one_hot(y), n_hidden=5, seed=7)
    c = fit_mlp(x, one_hot(y), n_hidden=5, seed=8)
    assert np.array_equal(a.w1, b.w1) and np.array_equal(a.w2, b.w2)
    assert not np.array_equal(a.w1, c.w1)


def test_balanced_weights_equalise_classes():
    labels = np.array([1] * 8 + [0] * 2 + [2] * 2)
    w = balanced_weights(labels)
    assert np.allclose([w[labels == k].sum() for k in range(3)], 4.0)
    assert np.isclose(w.mean(), 1.0)


def test_ruck_saliency_is_the_summed_absolute_jacobian():
    rng = np.random.default_rng(6)
    net = init_mlp(2, 5, 4, seed=1)
    x = rng.normal(size=(7, 5))
    eps = 1e-6
    want = np.zeros((2, 5))
    for i in range(5):
        e = np.zeros(5)
        e[i] = eps
        jac = (net.predict(x + e) - net.predict(x - e)) / (2 * eps)  # [2, 7, 3]
        want[:, i] = np.abs(jac).sum(axis=(1, 2))
    np.testing.assert_allclose(ruck_saliency(net, x, chunk=3), want, rtol=1e-6)


def test_saliency_ranks_informative_features_above_noise():
    x, y = _three_class(9, m=500, d=40, informative=(5, 17, 31))
    x[:, 20] *= 1000.0  # a loud noise column: standardising keeps scale from deciding saliency
    sal, order = ranked_saliency(x, one_hot(y), n_hidden=6, restarts=3, seed=0)
    assert set(order[:3]) == {5, 17, 31}
    assert sal[[5, 17, 31]].min() > 3 * np.delete(sal, [5, 17, 31]).max()
    assert np.isclose(sal.sum(), 1.0)


def test_standardise_keeps_constant_columns_finite():
    x = np.c_[np.arange(5.0), np.full(5, 3.0)]
    z, mean, scale = standardise(x)
    assert np.all(np.isfinite(z)) and np.allclose(z[:, 1], 0.0) and scale[1] == 1.0


def test_bad_shapes_are_refused():
    net = init_mlp(2, 4, 3)
    with pytest.raises(ValueError, match="inputs must be"):
        net.predict(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="labels must be"):
        one_hot(np.array([0, 3]))
    assert isinstance(net.net(1), MLP) and net.net(1).n_nets == 1

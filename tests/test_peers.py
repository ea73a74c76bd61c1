"""The peers of bench/peers: each finds known change points on synthetic signals, online equals its offline
reference, and the peer readers give what they promise on the shared recordings."""

import doctest
from pathlib import Path

import numpy as np
import pytest

from bench.peers import (
    barbic_pca,
    barbic_ppca,
    bocpd,
    common,
    data,
    kinematic,
    offline_cpd,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CMU = SHARED / "cmu86"
needs_cmu = pytest.mark.skipif(not (CMU / "86_01.amc").exists(), reason=f"shared CMU data absent ({CMU})")


def feed(stage, x):
    return [(c, k) for k in range(len(x)) for c in stage.process(x[k])]


def near(found, truth, tol):
    return all(any(abs(f - t) <= tol for f in found) for t in truth)


def pw_subspace(seed=1, n_seg=150, dims=8):
    """Three segments, each on its own random low-dimensional subspace (ranks 1, 2, 1), small noise."""
    rng = np.random.default_rng(seed)
    parts = [rng.normal(size=(n_seg, r)) @ rng.normal(size=(r, dims)) for r in (1, 2, 1)]
    return np.concatenate(parts) + 0.01 * rng.normal(size=(3 * n_seg, dims)), [n_seg, 2 * n_seg]


def pw_gauss(seed=1234567890):
    """Piecewise Gaussian: mean and scale change at 120 and 220."""
    rng = np.random.default_rng(seed)
    x = np.r_[rng.normal(0, 1, (120, 6)), rng.normal(1.5, 1, (100, 6)), rng.normal(-1, 0.5, (120, 6))]
    return x, [120, 220]


def wrist_path(stops=(60, 150, 240), n=300, seed=3):
    """Model points whose wrist moves along smooth strokes and stops (speed 0) at the given frames."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    edges = [0, *stops, n - 1]
    speed = np.zeros(n)
    for a, b in zip(edges[:-1], edges[1:]):
        speed[a:b + 1] = np.maximum(speed[a:b + 1], np.sin(np.pi * (t[a:b + 1] - a) / (b - a)))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    wrist = np.cumsum(speed)[:, None] * direction * (3.0 / 30.0)  # peak 3 arm lengths / s
    pts = np.zeros((n, 5, 3), dtype=np.float32)
    pts[:, 0] = wrist + 0.001 * rng.normal(size=(n, 3))
    return pts, list(stops)


def test_kinematic_finds_the_stops_and_online_equals_offline():
    pts, stops = wrist_path()
    stage = kinematic.SpeedMinima()
    got = feed(stage, pts)
    cuts = [c for c, _ in got]
    assert near(cuts, stops, 2) and len(cuts) == len(stops)
    assert all(k - c == stage.lag for c, k in got)  # decided exactly `lag` frames late
    assert cuts == kinematic.speed_minima_offline(pts)
    stage.reset()
    assert [c for c, _ in feed(stage, pts)] == cuts
    with pytest.raises(ValueError, match="smooth must be an odd number"):
        kinematic.SpeedMinima(smooth=4)


def test_kinematic_online_equals_offline_on_the_demo_session():
    take = data.joint_positions(data.DEMO)
    cuts = [c for c, _ in feed(kinematic.SpeedMinima(), take.model_points)]
    assert len(cuts) > 20
    assert cuts == kinematic.speed_minima_offline(take.model_points)


def test_barbic_pca_finds_subspace_changes_and_equals_its_svd_reference():
    x, truth = pw_subspace()
    stage = barbic_pca.PcaSegmenter(k=40, ell=5, i0_extra=10, k_sigma=3.0)
    cuts = [c for c, _ in feed(stage, x)]
    assert cuts == truth
    ref, trace = barbic_pca.pca_offline(x, k=40, ell=5, i0_extra=10, k_sigma=3.0)
    assert cuts == ref
    assert [t for t, _ in stage.trace] == [t for t, _ in trace]
    np.testing.assert_allclose([e for _, e in stage.trace], [e for _, e in trace], rtol=1e-7, atol=1e-9)
    assert barbic_pca.rank_for(np.array([5.0, 3.0, 1.0, 1.0]), 0.8) == 2


def test_barbic_ppca_finds_distribution_changes_and_equals_its_reference():
    x, truth = pw_gauss()
    stage = barbic_ppca.PpcaSegmenter(t=30, delta=3, r_peak=1.0)
    got = feed(stage, x)
    cuts = [c for c, _ in got]
    assert near(cuts, truth, 6) and len(cuts) == 2
    assert all(k - c >= stage.lag for c, k in got)
    ref, trace = barbic_ppca.ppca_offline(x, t=30, delta=3, r_peak=1.0)
    assert cuts == ref
    assert [t for t, _ in stage.trace] == [t for t, _ in trace]
    np.testing.assert_allclose([h for _, h in stage.trace], [h for _, h in trace], rtol=1e-6)


def test_bocpd_finds_changes_and_equals_the_unbounded_reference():
    x, truth = pw_gauss()
    stage = bocpd.Bocpd(warmup=40, hazard_frames=100, max_run=len(x))
    got = feed(stage, x)
    cuts = [c for c, _ in got]
    assert near(cuts, truth, 3) and len(cuts) == 2
    assert all(k - c == stage.lag for c, k in got)
    ref, q, post = bocpd.bocpd_offline(x, warmup=40, hazard_frames=100)
    assert cuts == ref
    np.testing.assert_allclose(stage.q, q, atol=1e-9)
    np.testing.assert_allclose(np.exp(post[1:]).sum(axis=1), 1.0)
    bounded = bocpd.Bocpd(warmup=40, hazard_frames=100, max_run=150)  # longer than any run: drops only the improbable
    assert [c for c, _ in feed(bounded, x)] == cuts


def test_ruptures_ceiling_finds_piecewise_constant_changes():
    rng = np.random.default_rng(1234567890)
    x = np.concatenate([rng.normal(m, 0.3, (80, 5)) for m in (0.0, 2.0, -1.0, 1.0)])
    assert offline_cpd.kernel_cpd(x, pen=5.0) == [80, 160, 240]
    assert offline_cpd.pelt(x, pen_per_dim=5.0, jump=1) == [80, 160, 240]
    assert offline_cpd.kernel_cpd(x[:15]) == []
    z = offline_cpd.zscore(np.c_[x[:, :1], np.ones(len(x))])
    assert np.allclose(z[:, 1], 0.0) and abs(z[:, 0].std() - 1) < 1e-12


def test_run_peer_feeds_frame_by_frame_and_times_it():
    x, truth = pw_gauss()
    run = common.run_peer(common.PEERS["BOCPD"], x, warmup=40, hazard_frames=100)
    assert near(run.boundaries, truth, 3) and run.per_frame_s > 0 and run.total_s >= run.per_frame_s
    assert all(d >= b for b, d in zip(run.boundaries, run.decided_at))
    off = common.run_peer(common.PEERS["KernelCPD rbf (offline)"], x, pen=5.0)
    assert np.isnan(off.per_frame_s) and off.decided_at == [len(x) - 1] * len(off.boundaries)


def test_docstring_examples():
    for mod in (kinematic, barbic_pca, barbic_ppca, bocpd):
        assert doctest.testmod(mod).failed == 0


def test_demo_reader():
    take = data.joint_positions(data.DEMO)
    assert take.joints.shape == (2250, 11, 3) and take.root == "" and take.flat.shape == (2250, 33)
    # the origin is livelaban's sternum (mean of CLAV and STRN): those two sit symmetric about it
    names = take.joint_names
    mid = (take.joints[:, names.index("CLAV")] + take.joints[:, names.index("STRN")]) / 2
    assert np.abs(mid).max() < 1e-5
    # the right arm's markers relative to the sternum are livelaban's own normalised points
    wrist = (take.joints[:, names.index("RWRA")] + take.joints[:, names.index("RWRB")]) / 2
    assert np.abs(wrist - take.model_points[:, 0]).max() < 1e-5
    assert np.abs(take.joints[:, names.index("RSHO")] - take.model_points[:, 2]).max() < 1e-5


@needs_cmu
def test_cmu_reader_joints_root_relative_and_heading_normalised():
    take = data.joint_positions(CMU / "86_01.amc")
    names = take.joint_names
    assert take.joints.shape == (1145, 31, 3) and take.root == "root" and take.flat.shape == (1145, 90)
    assert np.abs(take.joints[:, names.index("root")]).max() == 0.0
    arm = take.joints[:, names.index("rradius")] - take.joints[:, names.index("thorax")]
    assert np.abs(arm - take.model_points[:, 0]).max() < 1e-5  # the same frame as livelaban's points
    # heading: the thorax → right shoulder direction is +x (forward z about 0), up is +y, unit the arm
    sh = take.joints[:, names.index("rclavicle")] - take.joints[:, names.index("thorax")]
    assert np.median(sh[:, 0]) > 0.2 and abs(np.median(sh[:, 2])) < 0.05
    head = take.joints[:, names.index("head")]
    assert np.median(head[:, 1]) > 0.5  # the head above the root by more than half an arm
    arm_len = (np.linalg.norm(take.model_points[:, 2] - take.model_points[:, 1], axis=1)
               + np.linalg.norm(take.model_points[:, 1] - take.model_points[:, 0], axis=1))
    assert abs(np.median(arm_len) - 1.0) < 0.02


@needs_cmu
def test_cmu_readers_angles_and_truths():
    a = data.joint_angles_4d(CMU / "4d" / "amc_86_01.4d")
    raw = np.loadtxt(CMU / "4d" / "amc_86_01.4d")
    assert a.shape == (1145, 4) and np.array_equal(a, raw[::4])
    assert data.time2state_truth("86_01") == [147, 300, 502, 632, 820, 1012]
    bonn = data.bonn_boundaries("86_01")
    assert bonn[:2] == [27 / 4, 483 / 4] and len(bonn) == 26
    assert len(data.time2state_truth("86_02")) == 9


@needs_cmu
def test_frozen_settings_reproduce_their_tuning_score():
    """Each module's constants are the winners `tune.py` found: F1 at ±0.5 s against the Bonn truth of 86_01."""
    from bench.peers.tune import bonn_truth_86_01
    from livelaban.evaluate import boundary_scores

    take = data.joint_positions(CMU / "86_01.amc")
    truth = bonn_truth_86_01()
    expected = {"kinematic speed minima": 0.510, "Barbič PCA": 0.400, "Barbič PPCA": 0.600, "BOCPD": 0.417,
                "KernelCPD rbf (offline)": 0.690, "Pelt l2 (offline)": 0.621}
    for name, f1 in expected.items():
        peer = common.PEERS[name]
        run = common.run_peer(peer, take.model_points if peer.inputs == "model" else take.flat)
        got = boundary_scores(run.boundaries, truth, fps=30.0, n_frames=take.n_frames)["tolerances"][0.5]["f1"]
        assert got == pytest.approx(f1, abs=0.0015), name


def test_report_says_where_a_peer_wins_and_why():
    from bench import run_peers
    from bench.peers.common import PeerRun

    truth = [100, 200, 300, 400]
    ours = PeerRun([100, 250, 330, 500, 600, 700], [260, 410, 490, 660, 760, 860], 1e-3, 1.0)
    peer = PeerRun([101, 199, 302, 398], [110, 209, 312, 408], 1e-5, 0.01)
    rows = [run_peers._row("livelaban", "online", ours, truth, 900, 1e-3),
            run_peers._row("kinematic speed minima", "online", peer, truth, 900, 1e-3)]
    assert rows[1]["ratio"] == pytest.approx(100.0) and rows[1]["lag_s"] == pytest.approx(10 / 30)
    text = "\n".join(run_peers.table("toy", "A toy.", rows))
    assert "| livelaban | online | 0.20 | 0.20 |" in text
    assert "**kinematic speed minima wins** at ±0.25, ±0.5, ±1 s (F1 1.00 / 1.00 / 1.00 vs livelaban" in text
    assert "granularity is nearer the truth's (8.0 boundaries/min vs 8.0; livelaban 12.0)" in text
    assert "decides sooner (0.33 s vs 5.33 s after the boundary)" in text
    rows[1] = run_peers._row("kinematic speed minima", "online", PeerRun([], [], 1e-5, 0.01), truth, 900, 1e-3)
    assert "No peer beats livelaban" in "\n".join(run_peers.wins(rows))

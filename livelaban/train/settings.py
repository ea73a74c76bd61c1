"""The sizes of one training run (`TrainSettings`): the full run that makes the shipped model, and `QUICK`."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainSettings:
    """Sizes of one training run (`FULL` and `QUICK` are the two used)."""

    n_performers: int = 16
    test_fraction: float = 0.25
    n_val: int = 3
    max_shift: int = 5
    perturb: int = 5
    saliency_restarts: int = 5
    saliency_hidden: int = 10
    saliency_iter: int = 150
    curve_counts: tuple[int, ...] = (5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 120, 150)
    curve_restarts: int = 2
    curve_hidden: int = 10
    curve_iter: int = 200
    pca_variance: float = 0.95
    wide_hidden: int = 24
    hidden_variance: float = 0.95
    max_iter: int = 500
    variant_iter: int = 200
    l2_grid: tuple[float, ...] = (1e-3, 1e-2, 3e-2)
    boundary_error: int = 5  # variant net k trains on its shift plus an error in +-this per boundary (0: the paper)
    miscut_sessions: int = 8  # sessions whose gestures and mis-cut candidates the variant nets also see (0: the paper)
    miscut_per_session: int = 120  # mis-cut candidates per session and net
    miscut_gap: int = 8  # a candidate with an end more than this many frames from every transition is mis-cut
    miscut_weight: float = 0.3  # the mis-cut rows' total weight, relative to the well-cut rows'
    miscut_factors: tuple[str, ...] = ("space", "time", "weight", "flow")  # the factors whose nets see them
    # the share of the arm's mis-cut training sessions that flow, without holds (`session.generate_session(
    # flowing=True)`): session i flows when floor((i + 1) * share) > floor(i * share), so 0.5 makes the odd ones
    # flow (the leg's rule, which the leg always follows); 0: the shipped model. When > 0, the report also checks
    # the arm on as many flowing sessions as on sessions with holds (`check_auc`)
    arm_flowing: float = 0.0
    # the share of the arm's mis-cut training sessions spliced from pieces of real recordings (`splice.spliced`:
    # counted from the last session, so 0.5 makes the even ones of 8 spliced; 0: the shipped model); when > 0,
    # the report also checks the arm on as many held-out spliced sessions (`livelaban train --spliced SHARE`)
    arm_spliced: float = 0.0
    check_sessions: int = 2  # held-out sessions on which the report measures the candidates' confidence AUC
    session_s: float = 75.0  # length of each of those sessions
    l2: float = 1e-3
    saliency_l2: float = 1e-2
    # stylisation methods of the arm corpus (train/stylise.py): the shipped model is EMOTE's alone; ALL_METHODS
    # is issue #17's candidate (docs/model.md, "Effort on motion we did not make"; decision 35)
    methods: tuple[str, ...] = ("emote",)
    method_slots: int = 8  # takes per performer, factor and level of each method other than EMOTE
    real_fraction: float = 0.5  # the share of those takes whose base is a piece of a real recording (when given)


ALL_METHODS = ("emote", "warp", "dynamics")
FULL = TrainSettings()
QUICK = TrainSettings(
    n_performers=3,
    n_val=1,
    max_shift=1,
    saliency_restarts=1,
    saliency_iter=40,
    curve_counts=(10, 40),
    curve_restarts=1,
    curve_iter=60,
    wide_hidden=8,
    max_iter=150,
    variant_iter=60,
    l2_grid=(1e-3,),
    miscut_sessions=1,
    miscut_per_session=20,
    check_sessions=1,
    session_s=20.0,
    method_slots=2,
)

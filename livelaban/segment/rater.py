"""A limb's Effort rater: a second model that rates the limb's candidate segments for their Effort, while the
limb's votes stay its vote model's (docs/decisions.md 37).

The paper rates and votes with one ensemble. livelaban's arm ships two models: the vote model
(`effort.onnx`, trained on EMOTE strokes and generated sessions, whose votes the pickers are tuned to) and
the rating model (`effort-rating.onnx`, trained on three stylisation methods and real base motions, and
distilled), which rates motion made by others better but votes worse (docs/model.md, "Effort on motion we
did not make"). With a rater, a `Segment` event's Effort and `livelaban effort` come from the rater; the
boundary histogram does not change.

Both read one feature stream per limb: its selection is the vote model's features followed by those of the
rating model that the vote model does not read (`shared_selection`), so each feature is computed once, and
its segment lengths are the vote scorer's (min_len - 2m .. max_len + 2m for boundary shifts of ±m frames).
The rater takes its columns and its lengths (min_len - 2m_r .. max_len + 2m_r, m_r <= m) out of those rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from livelaban.errors import ConfigError
from livelaban.segment.scorer import IncrementalScorer, ScoredFrame


def shared_selection(vote_index: np.ndarray, rating_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The feature selection of a limb's stream (the vote model's `feature_index`, then the rating model's
    others in its order) and the rating model's columns in that selection."""
    vote = np.asarray(vote_index, dtype=np.int64)
    rating = np.asarray(rating_index, dtype=np.int64)
    extra = rating[~np.isin(rating, vote)]
    union = np.concatenate([vote, extra])
    position = {int(f): i for i, f in enumerate(union)}
    return union, np.array([position[int(f)] for f in rating], dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Rater:
    """The rating model's scorer on a limb's shared feature rows.

    `columns`: the rating model's features in the rows; `vote_width`: the vote model's (the first columns);
    `first_row`: the row of the rater's shortest feature length among the rows' lengths (2 (m - m_r)).
    """

    scorer: IncrementalScorer
    columns: np.ndarray
    vote_width: int
    first_row: int

    @classmethod
    def of(cls, scorer: IncrementalScorer, vote_scorer: IncrementalScorer, columns: np.ndarray,
           vote_width: int) -> Rater:
        """The rater of `scorer` beside the limb's `vote_scorer`: its candidate lengths must be the vote scorer's,
        its boundary shifts no wider (its feature rows lie inside the vote scorer's)."""
        if (scorer.min_len, scorer.max_len) != (vote_scorer.min_len, vote_scorer.max_len):
            raise ConfigError(f"the rating model's candidates ({scorer.min_len}..{scorer.max_len} frames) must be "
                              f"the vote model's ({vote_scorer.min_len}..{vote_scorer.max_len})")
        if scorer.max_shift > vote_scorer.max_shift:
            raise ConfigError(f"model.rating_path: the rating model's boundary variants (±{scorer.max_shift} "
                              f"frames) are wider than the vote model's (±{vote_scorer.max_shift}); use a "
                              "distilled rating model (livelaban distill)")
        return cls(scorer, np.asarray(columns, dtype=np.int64), int(vote_width),
                   scorer.feature_min_len - vote_scorer.feature_min_len)

    def score(self, end: int, rows: np.ndarray) -> ScoredFrame:
        """Rate the rater's segments from the limb's shared feature rows of the segments ending at `end`."""
        return self.scorer.score(end, self.rows(rows))

    def rows(self, rows: np.ndarray) -> np.ndarray:
        """The rating model's rows of the limb's shared rows: its lengths, its columns."""
        return rows[self.first_row : self.first_row + self.scorer.n_lengths][:, self.columns]

    def vote_rows(self, rows: np.ndarray) -> np.ndarray:
        """The vote model's columns of the shared rows."""
        return rows[:, :self.vote_width]

    def reset(self) -> None:
        self.scorer.reset()

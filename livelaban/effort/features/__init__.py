"""Segment scalars of the paper's Table 4: series x masks x scalars, by brute force and by fast paths.

Three paths compute the same numbers: `reference_features` (one segment, directly from the definition, in
`catalogue`), `batch_features` (many segments of a take: prefix sums and accumulated per-end / per-start
tables, in `batch`) and `FeatureStream` (all segments ending at the newest complete frame, O(1) per segment
and feature for the segment-independent series, in `stream`). Names, masks and the count: `docs/features.md`.
"""

from livelaban.effort.features.batch import batch_features
from livelaban.effort.features.catalogue import (
    MASKS,
    N_FEATURES,
    SCALARS,
    feature_names,
    reference_features,
)
from livelaban.effort.features.stream import FeatureStream

__all__ = ["MASKS", "N_FEATURES", "SCALARS", "FeatureStream", "batch_features", "feature_names", "reference_features"]

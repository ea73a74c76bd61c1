"""Segment: ratings made into boundaries.

`scorer` (rates every candidate segment as its end arrives, votes the well-classified ones) →
`histogram` (votes per frame, final when no more can come) → `peaks` (the pickers) → `segmenter` (one
performer's stages behind one `process`).
"""

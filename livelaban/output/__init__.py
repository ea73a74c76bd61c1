"""Output: what leaves livelaban.

`events` (Boundary, Segment, Status) → `osc` (UDP and TCP targets) and `printing` (stdout lines).
"""

"""`livelaban batch`: a whole archive of recordings segmented on a process pool or on Ray.

`discover` (files, folders, globs → recordings and output names) → `job` (one file, as `livelaban segment`
does it; the input and settings hashes) → `pool` or `ray_backend` (where the jobs run) → `store` (atomic
outputs and the records that make a rerun skip what is finished) → `summary` (the table). `runner.run_batch`
ties them together; docs/batch.md says how to use it.
"""

from livelaban.batch.runner import BatchReport, run_batch

__all__ = ["BatchReport", "run_batch"]

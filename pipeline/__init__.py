"""Ray orchestration of SplatLabel: stage DAG, shared store, manifests, resume, progress metrics.

The only package that imports ray (lazily, in `executors`, `cluster`, `progress`, `stages` and
the benchmarks); see docs/PIPELINE.md.
"""

"""The 2D source a job configures: built for the precompute stage, described for the driver's
semantics note and the evaluation (splatlabel.semantics)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .stages import cache_dir
from .store import local_file

if TYPE_CHECKING:
    from splatlabel.semantics.base import SemanticSource
    from splatlabel.semantics.config import SemanticsConfig

MODEL_CACHE = "models"  # folder of this node's cache holding a segmenter's files fetched from a
# store


def build_source(sem: SemanticsConfig) -> SemanticSource:
    """The 2D source a SemanticsConfig names (splatlabel.semantics.get_source)."""
    from splatlabel.semantics import get_source

    if sem.source == "oracle":
        return get_source("oracle", noise=sem.oracle_noise, seed=sem.seed)
    if sem.source == "segmenter":  # model and class map may sit in a store (s3://...)
        cache = cache_dir(MODEL_CACHE)
        return get_source("segmenter", model=sem.segmenter_model and local_file(
            sem.segmenter_model, cache), class_map=sem.segmenter_classes and local_file(
            sem.segmenter_classes, cache))
    if sem.source == "sam3":
        return get_source("sam3", checkpoint=sem.sam3_checkpoint)
    return get_source("parquet", store=sem.parquet_store)


def describe_semantics(sem: SemanticsConfig) -> dict[str, Any]:
    """What the job's 2D source is (name, settings, model hash), checked by building the source
    (a missing model or class map fails here, before anything is written). SAM 3 is described by
    its options only: loading its weights in the driver would cost minutes."""
    if sem.source == "sam3":
        from splatlabel.semantics.sam3 import checkpoint_dir as sam3_dir

        return {"source": "sam3", "settings": {"checkpoint": str(sam3_dir(sem.sam3_checkpoint))}}
    return build_source(sem).describe()

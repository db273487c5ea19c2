"""The names of the files a run writes into the store: every unit's bookkeeping files, the
sequence's run records and each stage's outputs (where they sit: pipeline/store.py's layout).

Names only, no imports: the driver, `status` and the stages all read them without loading the
library. The lock's claims (pipeline/lock.py) and the training checkpoints
(pipeline/checkpoints.py) name their own files, which nothing else reads.
"""

from __future__ import annotations

# In every unit's directory, work/<seq>/<stage>/<unit>/
MANIFEST_NAME = "_manifest.json"  # the commit marker of a unit
ERROR_NAME = "_error.json"  # the failure record of a unit
RUNNING_NAME = "_running.json"  # present while an attempt runs (stale after a killed worker)

# In the sequence's work folder, work/<seq>/
PLAN_FILE = "_plan.json"  # every unit of the last run, written once the chunks are known
CONFIG_FILE = "config.yaml"  # the last run's resolved settings and stage hashes (`--config`)
FAULT_MARKERS = "_faults"  # markers of injected faults that fire once (pipeline/faults.py)

# Stage outputs, in their unit's directory
SEMANTICS_FILE = "semantics.parquet"  # precompute: soft labels (splatlabel.semantics.store)
GAUSSIANS_FILE = "gaussians.parquet"  # train: the chunk's Gaussians (splatlabel.model I/O)
VIEWS_FILE = "view_labels.npz"  # views: per frame (key: its position) the views' class per point
COMPLETION_LABELS_FILE = "completion_labels.npz"  # views: per frame the geometry's class per
COMPLETION_PROBABILITY_FILE = "completion_probability.npz"  # point, and its probability
COMPLETION_ALTERNATIVE_FILE = "completion_alternative.npz"  # views, with shape checks on:
# per frame each point's most probable geometry class that is no object (int16, -1 = none)
VIEW_CLASSES_FILE = "view_top_classes.npz"  # views, with fusion on: per frame each point's
VIEW_PROBS_FILE = "view_top_probs.npz"  # top classes of the views' posterior, and their
# probabilities ([N, top_k]; splatlabel.extract.view_posteriors)
VIEW_FRAMED_FILE = "view_framed.npz"  # views, with fusion on: per frame 1 where some view's image
# held the point, seen or hidden (ViewPosterior.framed)
SHAPE_HEIGHT_FILE = "shape_height.npz"  # views, with shape checks on: per frame each point's
SHAPE_COLUMN_FILE = "shape_column.npz"  # height above the ground and its column share
# (splatlabel.extract.shapes.ShapeEvidence)
TRANSIENTS_FILE = "transients.npz"  # transients: per frame (key: its position) the sweeps that
# saw through each kept return (splatlabel.extract.transient_counts)
EVAL_POINTS_FILE = "points.json"  # evaluate: evaluator JSON (docs/FORMATS.md) of the point labels
EVAL_OCCUPANCY_FILE = "occupancy.json"  # evaluate: SSC scores of the occupancy grids

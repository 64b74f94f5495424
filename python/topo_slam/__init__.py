"""Multi-hypothesis topological SLAM on edge-ordered graphs.

After Tully, Kantor, Choset and Werner, "A Multi-Hypothesis Topological SLAM Approach for
Loop Closing on Edge-Ordered Graphs" (IROS 2009). The tree of hypotheses lives in Rust
(``topo_slam._core``); this package adds simulation, export and the command line.
"""

from topo_slam._core import (
    Hypothesis,
    HypothesisLimitExceeded,
    StepReport,
    TopoSlam,
    TrackingLost,
    genus,
    is_planar,
)
from topo_slam.options import PRESETS as presets

__all__ = [
    "Hypothesis",
    "HypothesisLimitExceeded",
    "StepReport",
    "TopoSlam",
    "TrackingLost",
    "genus",
    "is_planar",
    "presets",
]
__version__ = "0.1.0"

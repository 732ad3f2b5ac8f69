"""Remaining noise removal (thesis 4.3.3.2.6): whatever no step claimed is noise."""

from __future__ import annotations

import numpy as np

from qtm_live.geometry.state import Labelling


def run(lab: Labelling) -> int:
    """Count tracklets that end up with no labelled sample (they are left out of the output)."""
    labelled = np.zeros(lab.take.n_tracklets, dtype=bool)
    own = lab.owner[lab.owner >= 0]
    labelled[np.unique(own)] = True
    return int(np.count_nonzero(lab.take.present.any(axis=0) & ~labelled))

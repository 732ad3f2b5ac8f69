"""The geometry-based labeller of thesis chapter 4 (section 4.3.3), as a whole-take chain.

Data flow (one module per step; `offline.label_take` runs them in this order):

    take.Take (raw trajectories = tracklets)  +  reference.Reference (T-pose or calibration)
      -> pelvis (from qtm_live.pelvis, or given)               tolerances.Tolerances
      -> shoulders (alg. 7, side by waists: alg. 8) -> chest -> stomach
      -> roi (near-outlier removal: four spheres)
      -> hips -> knees -> calves_ankles (one-missing-ankle case) -> head -> elbows -> hands
      -> leftover (remaining noise)  -> reconstruct (dropped ankle on the two-sphere circle)
    state.Labelling records which tracklet is which marker in each frame; every merge passes
    intersection.resolve (tracklets of one marker never overlap in time) and every choice a
    person may want to check is a decisions.Decision, listed by report.py.
"""

"""The geometry-based labeller of thesis chapter 4 (section 4.3.3), as a whole-take chain.

Data flow (one module per step; `offline.label_take` runs them in this order, twice: the second
sweep finds fragments whose references were unlabelled the first time):

    take.Take (raw trajectories = tracklets)
      + reference.Reference (calibration trial, else calibration.synthetic_calibration: the
        synthetic swimmer's range of motion, else the T-pose) -> tolerances.Tolerances
      -> pelvis (pelvis_source: the live pelvis stage, voted per tracklet; or given)
      -> pelvis_check (a waist swap would mirror the body: the shoulders vote)
      -> shoulders (alg. 7, side by waists: alg. 8) -> chest -> stomach
      -> roi (near-outlier removal: four spheres)
      -> hips -> knees -> calves_ankles (one-missing-ankle case) -> head -> elbows -> hands
      -> pelvis_fill (second sweep) -> leftover (remaining noise)
      -> reconstruct (a marker never seen: ankle on the knee/calf sphere circle)
    match: the shared detection (distance, rigidity, angle and pelvis-plane-side checks, with
      checks.Context building them from the reference); state.Labelling: which tracklet is which
      marker in each frame; every merge passes intersection.resolve (tracklets of one marker never
      overlap in time); decisions.Decision: every choice a person may want to check (report.py).
    live.FrameChain: the same chain on one frame, for the `label_geometry` stage.
    fragment: breaks a labelled take into a raw one with truth (tests, benchmark).
"""

"""The better of two labellers: the geometry labeller's evidence in the published labels.

- `votes`  `GeometryVotes`, the channel from `label_geometry` (after publishing, or in the
           monitor worker) to the `fuse` stage before publishing: per-identity vote snapshots
           by frame number, read with a fixed lag.
- `rule`   `fuse_labels`, the per-frame rule that combines the LSTM's labels with the votes.
"""

"""Incremental tracklet stitching, built from small swappable parts (after Stone-Soup):

- `history`    per-trajectory state in numpy arrays (shared with the cleaning stages);
- `types`      the data: Track, Loss, Join;
- `predictor`  where a lost marker should be now (own motion; rigid segment once labelled);
- `associator` gate and solve births-to-losses with the Hungarian algorithm;
- `initiator`  which new tracklets may start a track or be joined;
- `deleter`    when a lost track is given up;
- `store`      the tracks, their tracklets and the lookup from trajectory id to track id;
- `feedback`   the labeller's per-track labels, fed back for the next frame.
"""

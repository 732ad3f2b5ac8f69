"""The windowed LSTM labeller (thesis chapter 5), made causal.

Data flow per frame: aligned positions of the usable points -> `features` (per track: its
neighbours relative to it, ordered by distance) -> `model` (LSTM state stepped per track) ->
`evidence` (accumulated log-probabilities per track) -> `assign` (Hungarian with hysteresis)
-> `postprocess` (rigid-segment checks, Procrustes fill). `dataset` and `train` build and fit
the model offline; `checkpoint` stores it; `calibrate` adapts it to one subject.
"""

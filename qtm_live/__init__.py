"""qtm-live: live labelling of passive-marker motion capture over the QTM RT protocol.

Data flow: QTM RT (or replay) -> source -> stages (cleaning, stitching, pelvis, labelling)
-> labelled frames -> publishers (WebSocket, RT out, Redis).
"""

__version__ = "0.1.0"

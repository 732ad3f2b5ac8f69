"""Imports every module under qtm_live.stages so that each stage registers itself
(see base.register_stage). A new stage module needs no edit here."""

from __future__ import annotations

import importlib
import pkgutil

import qtm_live.stages as _pkg

for _info in pkgutil.walk_packages(_pkg.__path__, prefix=f"{_pkg.__name__}."):
    if not _info.name.rsplit(".", 1)[-1].startswith("_") and _info.name != __name__:
        importlib.import_module(_info.name)

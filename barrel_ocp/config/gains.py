"""Controller gains files: the gains a file may set, reading one, and an axis's gains.

A gains file is TOML with a table ``[gains]`` of the keys of `GAINS`, in SI units (the
file `barrel-ocp tune` writes, and `barrel-ocp simulate --gains FILE` reads).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .model_file import load_model

#: Gains a gains file may set: {key: SI unit}; key k sets the parameter controller.k.
GAINS = {"pos_kp": "1/s", "pos_ki": "1/s^2", "vel_kp": "", "vel_ki": "1/s", "vel_kd": "s",
         "k_vff": "", "k_dff": "", "k_pf": "m/Pa", "k_fc": "m s", "fc_lead": "s"}


def read_gains(path) -> dict:
    """A gains file (TOML, table [gains] with the keys of GAINS, SI units) ->
    {controller parameter: value}."""
    mf = load_model(path) if Path(path).is_file() else None
    if mf is None:
        raise InputError(f"gains file {path} not found")
    extra = sorted(set(mf.data) - {"gains", "meta"})
    if extra:
        from .model_file import nearest
        raise InputError(f"{path}: a gains file holds [gains] (and [meta]) only, not "
                         f"[{extra[0]}]{nearest(extra[0], ['gains', 'meta'])}")
    g = mf.data.get("gains")
    if not isinstance(g, dict) or not g:
        raise InputError(f"{path}: no [gains] table (keys: {', '.join(GAINS)})")
    out = {}
    for k, v in g.items():
        if k not in GAINS:
            raise InputError(f"{path}: unknown gain {k!r}; allowed: {', '.join(GAINS)}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(f"{path}: gain {k} = {v!r} is not a finite number")
        out[f"controller.{k}"] = float(v)
    return out


def gains_of(axis) -> dict:
    """{gain key: value} of an ElevationAxis (its controller parameters)."""
    return {k: axis.values[f"controller.{k}"] for k in GAINS}

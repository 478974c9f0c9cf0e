"""Results as NetCDF-4 files that load back identically (values, dtypes, attributes)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

_BOOL_FLAG = "biosteer_bool"


def save_result(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write ``ds`` to ``path`` (NetCDF-4, compressed), atomically.

    Booleans become int8 with an attribute that restores them; the file is first written to a
    temporary name in the same folder and renamed, so a crash never leaves a half file.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    encoded = ds.copy()
    encoding = {}
    for name, var in ds.data_vars.items():
        if var.dtype == bool:
            encoded[name] = var.astype(np.int8)
            encoded[name].attrs = {**var.attrs, _BOOL_FLAG: 1}
        if var.dtype.kind in "fiu" or var.dtype == bool:
            encoding[name] = {"zlib": True, "complevel": 4}
    tmp = out.with_name(f".{out.name}.tmp")
    encoded.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
    os.replace(tmp, out)
    return out


def load_result(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read a result written by ``save_result`` fully into memory."""
    try:
        handle = xr.open_dataset(path, engine="netcdf4")
    except OSError as err:
        raise ValueError(f"{path}: not a NetCDF result file ({err.strerror or err})") from None
    with handle:
        ds = handle.load()
    for name, var in ds.data_vars.items():
        if var.attrs.get(_BOOL_FLAG) == 1:
            attrs = {k: v for k, v in var.attrs.items() if k != _BOOL_FLAG}
            ds[name] = var.astype(bool)
            ds[name].attrs = attrs
    return ds

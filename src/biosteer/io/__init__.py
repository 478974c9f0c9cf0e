"""Files: results as NetCDF (and Zarr for large runs)."""

from biosteer.io.netcdf import load_result, save_result

__all__ = ["load_result", "save_result"]

"""Simulation of n agents under a steering law, recorded as an xarray Dataset."""

from biosteer.simulate.engine import n_steps_for, simulate
from biosteer.simulate.record import MemoryRecorder, Recorder
from biosteer.simulate.speed import ConstantSpeed, SinusoidSpeed, TableSpeed, as_speed_fn

__all__ = [
    "ConstantSpeed",
    "MemoryRecorder",
    "Recorder",
    "SinusoidSpeed",
    "TableSpeed",
    "as_speed_fn",
    "n_steps_for",
    "simulate",
]

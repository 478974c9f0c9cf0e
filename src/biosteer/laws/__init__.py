"""Steering laws: pure functions from agent state to natural curvatures."""

from biosteer.laws.base import Controls, Diagnostic, Law, polarization, turn_rate
from biosteer.laws.tva import TVAParams, make_tva, tva_step_controls

__all__ = [
    "Controls",
    "Diagnostic",
    "Law",
    "TVAParams",
    "make_tva",
    "polarization",
    "turn_rate",
    "tva_step_controls",
]

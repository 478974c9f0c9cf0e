"""Rigid-body geometry of self-steering agents: frames and exact zero-order-hold steps."""

from biosteer.geometry.exact_step import exact_step
from biosteer.geometry.frames import (
    frames_from_headings,
    frames_from_tangents,
    headings_from_frames,
    orthonormality_error,
    random_frames,
    rotation_2d,
)
from biosteer.geometry.state import AgentState

__all__ = [
    "AgentState",
    "exact_step",
    "frames_from_headings",
    "frames_from_tangents",
    "headings_from_frames",
    "orthonormality_error",
    "random_frames",
    "rotation_2d",
]

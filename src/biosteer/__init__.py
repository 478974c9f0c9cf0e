"""biosteer: biomimetic steering laws for collective motion.

Self-steering agents in natural Frenet frames (2D and 3D), Topological Velocity Alignment (TVA),
Mutual Motion Camouflage (MMC), a Pioneer 3-DX test-bed and a ROS 2 runtime.

Layers (imports point one way): geometry -> neighbours/laws -> simulate -> analysis ->
(io, viz, testbed, runtime) -> cli.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("biosteer")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

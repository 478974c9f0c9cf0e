"""Robots: the backend Protocol every robot platform satisfies, and the fixed-rate control loop.

The kinematic test-bed, the MuJoCo test-bed and the ROS 2 transport all implement
``RobotBackend``; the control loop only ever talks to that Protocol.
"""

from biosteer.robots.protocol import Command, PoseBatch, RobotBackend

__all__ = ["Command", "PoseBatch", "RobotBackend"]

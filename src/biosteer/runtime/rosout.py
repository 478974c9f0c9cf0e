"""biosteer's operator notices on ``/rosout``, as every ROS 2 node logs.

A ROS 2 node publishes its log lines as ``rcl_interfaces/msg/Log`` on ``/rosout`` (reliable,
transient local, keep-last 1000, 10 s lifespan: ``qos.ROSOUT``); ``ros2 topic echo /rosout``,
rqt_console and rosbag2 read them there. ``deploy`` over ROS 2 sends each line it reports to the
operator (the drivers' timeout warning, pose rejections, robots lost and back, e-stop events)
there too, under its node's name (``dds.node_name``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from biosteer.runtime import dds
from biosteer.runtime.qos import ROSOUT

ROSOUT_TOPIC = "/rosout"

DEBUG, INFO, WARN, ERROR, FATAL = 10, 20, 30, 40, 50
"""``rcl_interfaces/msg/Log`` levels."""


class Rosout:
    """A ``/rosout`` writer on this process's participant.

    Parameters
    ----------
    config : DdsConfig of the participant.
    name : logger name; default the announced node's (``dds.node_name``), else ``biosteer``.
    on_failure : called with a line for the first write that fails (a log line must never
        stop a control loop: ``log`` raises nothing, counts the failures in ``failures`` and
        goes on with the next line). Default: stderr.
    """

    def __init__(self, config: dds.DdsConfig, name: str | None = None,
                 on_failure: Callable[[str], None] | None = None) -> None:
        from biosteer.runtime.messages import Log

        self._log = Log
        self.name = name or dds.node_name() or "biosteer"
        self._on_failure = on_failure or (lambda line: print(line, file=sys.stderr, flush=True))
        self.failures = 0
        """Lines that could not be published."""
        self._writer = dds.writer(config, ROSOUT_TOPIC, Log, dds.dds_qos(ROSOUT))

    def log(self, level: int, text: str, function: str = "") -> None:
        """Publish one line at ``level`` (stamped with the wall clock, UNIX time)."""
        from biosteer.runtime.messages import Time

        if level not in (DEBUG, INFO, WARN, ERROR, FATAL):
            raise ValueError(f"level: must be one of 10, 20, 30, 40, 50, got {level!r}")
        try:
            self._writer.write(self._log(stamp=Time.from_seconds(time.time()), level=level,
                                         name=self.name, msg=text, function=function))
        except Exception as err:  # whatever DDS raises: the loop goes on
            self.failures += 1
            if self.failures == 1:
                self._on_failure(f"{self.name}: {ROSOUT_TOPIC}: a line could not be published "
                                 f"({type(err).__name__}: {err}); the run goes on")

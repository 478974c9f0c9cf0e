"""An rclpy node that reads ``/rosout`` as rqt_console does, and engages the e-stop.

Run with the ROS 2 venv's Python: ``rclpy_rosout.py NODE SECONDS``. It subscribes
``rcl_interfaces/msg/Log`` on ``/rosout`` (reliable, transient local, keep-last 1000: lines
published before it joined arrive too), publishes ``std_msgs/Bool`` true on ``/estop``
(reliable, transient local) after 2 s, listens SECONDS in all and prints one JSON line: every
Log from the logger NODE (level, msg, stamp in s), and the rclpy node's own name.
"""

import json
import sys
import time


def main() -> None:
    import rclpy
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool

    wanted, seconds = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("rosout_probe")
    lines: list = []

    def got(msg: Log) -> None:
        if msg.name == wanted:
            lines.append({"level": int(msg.level), "msg": msg.msg,
                          "stamp": msg.stamp.sec + 1e-9 * msg.stamp.nanosec})

    console = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(Log, "/rosout", got, console)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    estop = node.create_publisher(Bool, "/estop", latched)
    start = time.monotonic()
    engaged = False
    while time.monotonic() < start + seconds:
        rclpy.spin_once(node, timeout_sec=0.1)
        if not engaged and time.monotonic() > start + 2.0:
            estop.publish(Bool(data=True))
            engaged = True
    print(json.dumps({"lines": lines, "listener_started": time.time() - seconds}))
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

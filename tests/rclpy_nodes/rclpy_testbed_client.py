"""An rclpy node that uses ``biosteer testbed`` as a ROS 2 user would.

Run with the ROS 2 venv's Python: ``rclpy_testbed_client.py NAMES DRIVE_S``. It subscribes
every robot's ``/<name>/pose`` (sensor-data QoS) and ``/<name>/sonar`` (``sensor_msgs/Range``),
and publishes a ``Twist`` (0.2 m/s, 0.3 rad/s; rclpy's default QoS) at 20 Hz on the first
robot's ``/<name>/cmd_vel`` for DRIVE_S s, from when the test-bed has matched the publisher.
Prints one JSON line: poses and sonar frames received per robot, and each robot's first and
last pose (x, y, heading).
"""

import json
import math
import sys
import time


def main() -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Range

    names = sys.argv[1].split(",")
    drive = float(sys.argv[2])
    poses = {name: [] for name in names}
    sonar = {name: set() for name in names}
    counts = {name: 0 for name in names}

    rclpy.init()
    node = rclpy.create_node("testbed_client")

    def on_pose(name: str):
        def take(msg: PoseStamped) -> None:
            q = msg.pose.orientation
            yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            poses[name].append((msg.pose.position.x, msg.pose.position.y, yaw))
            counts[name] += 1
        return take

    def on_range(name: str):
        def take(msg: Range) -> None:
            sonar[name].add(msg.header.frame_id)
        return take

    keep = [node.create_subscription(PoseStamped, f"/{n}/pose", on_pose(n),
                                     qos_profile_sensor_data) for n in names]
    keep += [node.create_subscription(Range, f"/{n}/sonar", on_range(n),
                                      qos_profile_sensor_data) for n in names]
    cmd = node.create_publisher(Twist, f"/{names[0]}/cmd_vel", 10)
    end = time.monotonic() + 30
    while time.monotonic() < end and not all(counts.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
    # drive only once the test-bed's cmd_vel reader has matched this publisher (rclpy's
    # default QoS is volatile: what is published before the match is never delivered)
    while time.monotonic() < end and cmd.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    first = {n: (poses[n][-1] if poses[n] else None) for n in names}
    stop = time.monotonic() + drive
    last = 0.0
    while time.monotonic() < stop:
        rclpy.spin_once(node, timeout_sec=0.01)
        if time.monotonic() - last >= 0.05:
            msg = Twist()
            msg.linear.x, msg.angular.z = 0.2, 0.3
            cmd.publish(msg)
            last = time.monotonic()
    print(json.dumps({"poses": counts, "sonar": {n: sorted(s) for n, s in sonar.items()},
                      "first": first, "last": {n: (poses[n][-1] if poses[n] else None)
                                               for n in names}}))
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

"""An rclpy node that publishes one robot's sonar ring as a robot driver does.

Run with the ROS 2 venv's Python: ``rclpy_sonar.py NAME N_SONAR SECONDS``. For SECONDS it
publishes, at 20 Hz per sonar, ``sensor_msgs/Range`` on ``/<NAME>/sonar`` (sensor-data QoS)
with ``frame_id = "<NAME>/sonar_<k>"``, ``range = 0.25 + 0.1 k`` m (sonar 0 sees nothing:
``+inf``) and, where this distro's Range has it, ``variance = 0.01``. Prints one JSON line:
how many it published, the ``time.monotonic()`` of its first and last ring, and whether the
message type has ``variance`` (ROS 2 Kilted on).
"""

import json
import math
import sys
import time


def main() -> None:
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Range

    name, n_sonar, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("sonar_driver")
    pub = node.create_publisher(Range, f"/{name}/sonar", qos_profile_sensor_data)
    has_variance = "variance" in Range.get_fields_and_field_types()
    sent = 0
    first = time.monotonic()
    end = first + seconds
    while (last := time.monotonic()) < end:
        for k in range(n_sonar):
            msg = Range()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.header.frame_id = f"{name}/sonar_{k}"
            msg.radiation_type = Range.ULTRASOUND
            msg.field_of_view, msg.min_range, msg.max_range = 0.26, 0.1, 5.0
            msg.range = math.inf if k == 0 else 0.25 + 0.1 * k
            if has_variance:
                msg.variance = 0.01
            pub.publish(msg)
            sent += 1
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"sent": sent, "first": first, "last": last,
                      "has_variance": has_variance}))
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

"""An rclpy node that plays a lab against ``biosteer deploy``: simulated robots in ROS 2.

Run with the ROS 2 venv's Python: ``rclpy_lab.py NAMES POSE_QOS DRIVE_S``. For each robot
name it publishes ``geometry_msgs/PoseStamped`` on ``/<name>/pose`` at 50 Hz
(``POSE_QOS`` = ``reliable``: rclpy's default, reliable keep-last 10; ``best_effort``: the
sensor-data profile) and, as a robot's driver does, its sonar ring on ``/<name>/sonar`` at
10 Hz (``sensor_msgs/Range``, sensor-data QoS, ``frame_id = "<name>/sonar_<k>"``, k < 8,
``range = +inf``: open floor, nothing in range; deploy holds a robot whose sonar it does not
hear), subscribes ``/<name>/cmd_vel`` (default QoS) and drives a unicycle with the ``Twist`` it
receives. Once every robot has had a moving command (deploy's loop runs:
the zero command deploy sends each robot before it has poses does not count) it drives for
DRIVE_S s, then publishes ``std_msgs/Bool`` true on ``/estop`` (reliable, transient local) and
listens 2 s more. Poses go out from the start until then (at most 60 s). Prints one JSON line:
polarization at the first moving command and before the e-stop, the commands received, the
non-zero ones after the e-stop had 0.5 s to act.
"""

import json
import math
import sys
import time


def main() -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.qos import (
        DurabilityPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
    )
    from sensor_msgs.msg import Range
    from std_msgs.msg import Bool

    names = sys.argv[1].split(",")
    pose_qos = 10 if sys.argv[2] == "reliable" else qos_profile_sensor_data
    drive = float(sys.argv[3])
    n = len(names)
    x = [0.6 * (i % 2) for i in range(n)]
    y = [0.6 * (i // 2) for i in range(n)]
    heading = [1.4 * math.sin(1.7 * i + 0.4) for i in range(n)]
    v, w = [0.0] * n, [0.0] * n
    got = [0] * n
    moved = [False] * n
    after_estop = {"commands": 0, "non_zero": 0}
    estop_at = [math.inf]

    rclpy.init()
    node = rclpy.create_node("lab_robots")
    pubs = [node.create_publisher(PoseStamped, f"/{name}/pose", pose_qos) for name in names]
    rings = [node.create_publisher(Range, f"/{name}/sonar", qos_profile_sensor_data)
             for name in names]

    def on_cmd(i: int):
        def take(msg: Twist) -> None:
            v[i], w[i] = msg.linear.x, msg.angular.z
            got[i] += 1
            moved[i] = moved[i] or msg.linear.x != 0
            if time.monotonic() > estop_at[0] + 0.5:
                after_estop["commands"] += 1
                after_estop["non_zero"] += int(msg.linear.x != 0 or msg.angular.z != 0)
        return take

    subs = [node.create_subscription(Twist, f"/{name}/cmd_vel", on_cmd(i), 10)
            for i, name in enumerate(names)]
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    estop = node.create_publisher(Bool, "/estop", latched)

    def polarization() -> float:
        return math.hypot(sum(map(math.cos, heading)), sum(map(math.sin, heading))) / n

    def publish() -> None:
        now = time.time()
        for i in range(n):
            msg = PoseStamped()
            msg.header.stamp.sec = int(now)
            msg.header.stamp.nanosec = int((now - int(now)) * 1e9)
            msg.header.frame_id = "world"
            msg.pose.position.x, msg.pose.position.y = x[i], y[i]
            msg.pose.orientation.z = math.sin(0.5 * heading[i])
            msg.pose.orientation.w = math.cos(0.5 * heading[i])
            pubs[i].publish(msg)

    def sonar() -> None:
        for name, ring in zip(names, rings, strict=True):
            for k in range(8):
                msg = Range()
                msg.header.stamp = node.get_clock().now().to_msg()
                msg.header.frame_id = f"{name}/sonar_{k}"
                msg.radiation_type = Range.ULTRASOUND
                msg.field_of_view, msg.min_range, msg.max_range = 0.26, 0.1, 5.0
                msg.range = math.inf
                ring.publish(msg)

    period, last = 0.02, time.monotonic()
    sonar_period, last_sonar = 0.1, -math.inf
    start = time.monotonic()
    first_cmd = None
    p0 = p_before = math.nan
    end = start + 60.0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.0)
        now = time.monotonic()
        if now - last >= period:
            dt, last = now - last, now
            for i in range(n):
                x[i] += v[i] * math.cos(heading[i]) * dt
                y[i] += v[i] * math.sin(heading[i]) * dt
                heading[i] = math.atan2(math.sin(heading[i] + w[i] * dt),
                                        math.cos(heading[i] + w[i] * dt))
            publish()
        if now - last_sonar >= sonar_period:
            last_sonar = now
            sonar()
        if first_cmd is None and all(moved):
            first_cmd, p0 = now, polarization()
            end = now + drive + 2.5
        if first_cmd is not None and now >= first_cmd + drive and math.isinf(estop_at[0]):
            p_before = polarization()
            estop.publish(Bool(data=True))
            estop_at[0] = now
        time.sleep(0.002)
    print(json.dumps({"polarization_start": p0, "polarization_before_estop": p_before,
                      "commands": got, "after_estop": after_estop,
                      "waited_for_first_command_s": (first_cmd or math.nan) - start,
                      "speeds": v}))
    for s in subs:
        node.destroy_subscription(s)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

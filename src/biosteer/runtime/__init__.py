"""The ROS 2 runtime: the control loop on real (or virtual) robots over DDS.

- ``messages``: ROS 2 standard messages as Cyclone DDS types (and biosteer's MCAP tick record);
- ``dds``: the loopback and lab DDS configurations, participant, ROS 2 QoS profiles;
- ``lab``: the LAB.toml schema (robots and topics, law, rate, limits, arena, pose source);
- ``ros2_backend``: a ``RobotBackend`` over ROS 2 topics; ``mocap``: poses from a
  motion-capture system; ``safety``: the safety wrapper every deployment runs inside;
- ``deploy``, ``testbed_node``: the two processes of ``biosteer deploy`` / ``biosteer testbed``;
- ``mcap_log``: MCAP logs and their conversion to results Datasets; ``viewer``: Rerun.

Every module imports its heavy dependency (cyclonedds, mcap, motioncapture, rerun) lazily or is
imported only where it is needed; ``import biosteer.runtime`` loads none of them.
"""

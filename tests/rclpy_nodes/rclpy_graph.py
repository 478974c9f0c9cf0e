"""An rclpy node that reads the ROS 2 graph (what ``ros2 node list`` and rqt_graph show).

Run with the ROS 2 venv's Python: ``rclpy_graph.py TIMEOUT NODE...``. It spins until every
NODE is listed by ``get_node_names_and_namespaces()`` with at least one publisher or
subscription and the graph has not changed for ``SETTLED`` s (or TIMEOUT s pass), and prints
one JSON line: the nodes, and per biosteer node its publishers and subscriptions with their
types, and the rmw implementation. A node's endpoints are discovered one by one as it creates
them; a graph read at the first of them (a loaded machine's discovery) misses the rest.
"""

import json
import sys
import time

SETTLED = 2.0


def main() -> None:
    import rclpy

    timeout, wanted = float(sys.argv[1]), set(sys.argv[2:])
    rclpy.init()
    node = rclpy.create_node("graph_probe")
    end = time.monotonic() + timeout
    pubs: dict = {}
    subs: dict = {}
    nodes: list = []
    seen, since = "", time.monotonic()
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.2)
        nodes = node.get_node_names_and_namespaces()
        for name, ns in nodes:
            if name in wanted:
                pubs[name] = node.get_publisher_names_and_types_by_node(name, ns)
                subs[name] = node.get_subscriber_names_and_types_by_node(name, ns)
        now = json.dumps([sorted(nodes), pubs, subs], sort_keys=True, default=str)
        if now != seen:
            seen, since = now, time.monotonic()
        if all(pubs.get(n) or subs.get(n) for n in wanted) and \
                time.monotonic() - since >= SETTLED:
            break
    print(json.dumps({"rmw": rclpy.get_rmw_implementation_identifier(),
                      "nodes": [[n, ns] for n, ns in nodes], "publishers": pubs,
                      "subscriptions": subs}))
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

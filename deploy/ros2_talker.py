"""A ROS 2 robot driver on rmw_zenoh, without ROS: publishes a robot's LaserScan on
``<ns>/scan`` and nav_msgs/Odometry on ``<ns>/odom`` (best effort, keep-last 5, as lidar
drivers do) with the rmw_zenoh attachment and node / publisher tokens. `mrmap sim-robot
--ros2` drives a sim2d body through it; tests and bench.latency use it as the robot."""

from __future__ import annotations

from mrmap.center.ros2_bridge import RosNode, RosPublisher
from mrmap.protocol import rmw_zenoh as rz
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.messages import Pose2, Scan
from mrmap.robot_agent.sources import frames_until


class Ros2Talker:
    """node ``<namespace>/<node>`` with a scan and an odometry publisher on `session`."""

    def __init__(self, session, namespace: str, domain: int = 0, node: str = "mrmap_driver",
                 scan_topic: str = "scan", odom_topic: str = "odom"):
        self.namespace = namespace
        self._node = RosNode(session, domain, node, rm.ros2_typestore(), namespace)
        self._ts = self._node.typestore
        self.scan = RosPublisher(session, self._node, rz.fully_qualified(namespace, scan_topic),
                                 rm.LASER_SCAN_TYPE, rz.SENSOR_QOS)
        self.odom = RosPublisher(session, self._node, rz.fully_qualified(namespace, odom_topic),
                                 rm.ODOMETRY_TYPE, rz.SENSOR_QOS)

    def publish(self, scan: Scan, odom_pose: Pose2, frame_prefix: str = "") -> None:
        """The odometry at the scan's stamp, then the scan (the agent pairs them by stamp)."""
        self.odom.publish(rm.odometry_msg(self._ts, scan.stamp, odom_pose,
                                          f"{frame_prefix}odom", f"{frame_prefix}base_link"))
        self.scan.publish(rm.laser_scan_msg(self._ts, scan, f"{frame_prefix}laser"))

    def publish_raw(self, which: str, cdr: bytes) -> None:
        """Already serialized CDR (a ROS 2 bag's bytes) on the scan or odom publisher."""
        (self.scan if which == "scan" else self.odom).put_raw(cdr)

    def close(self) -> None:
        self.scan.undeclare()
        self.odom.undeclare()
        self._node.undeclare()


def run_ros2_driver(conf_json5: str, source, robot_id: str, domain: int, stop) -> int:
    """Every frame of `source` (a SimSource) as ROS 2 samples in namespace /<robot_id>, until
    it is finished or `stop` is set; returns the number of scans published. A client whose
    router is not up yet waits for it, saying so once (protocol.session_wait), as the other
    clients do; NoRouterError when it does not come."""
    import zenoh

    from mrmap.protocol.session_wait import connect_endpoints, open_waiting

    published = 0
    zconf = zenoh.Config.from_json5(conf_json5)
    where = ", ".join(connect_endpoints(conf_json5)) or "its connect endpoints"
    with open_waiting(lambda: zenoh.open(zconf), where, stop) as session:
        talker = Ros2Talker(session, f"/{robot_id}", domain)
        try:
            for frame in frames_until(source, stop):
                talker.publish(frame.scan, frame.odom_pose, f"{robot_id}/")
                published += 1
        finally:
            talker.close()
    return published

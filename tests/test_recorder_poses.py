"""A recorder takes each robot's pose and truth from its agent's raw-frame batches: with
only a recorder up, the agent's pose and truth puts find no subscriber (nothing leaves its
process for them), and the recording still holds every frame's pose and truth as the
agent's own PoseStamped bytes; a viewer that asks for the pose stream itself still gets it;
a driver's robot's pose and truth keys, or an older agent's (batches without poses), are
taken as before."""

import time

import numpy as np
import pytest
from zenoh_pair import recorder_on_peers, until

from mrmap.deploy.viewer.fleet import FleetSubscriptions
from mrmap.deploy.viewer.state import ViewState
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Odometry, PoseStamped, Scan
from mrmap.robot_agent.agent import AgentResult, _Publish
from mrmap.robot_agent.scan_stream import RawFrameStream, ScanStream, ViewerStreams
from mrmap.robot_agent.sources import Frame

pytestmark = pytest.mark.integration  # real Zenoh sessions on loopback

FRAMES = 80  # 2.5 puts of RAW_FRAMES_PER_PUT frames (201 beams fit 32 a put): the last at close


def _scan(stamp: float) -> Scan:
    return Scan(stamp, -1.0, 0.01, 0.1, 30.0, np.linspace(1.0, 5.0, 201, dtype=np.float32))


def _frame(k: int) -> tuple[Frame, tuple]:
    stamp = 100.0 + 0.025 * k
    frame = Frame(stamp, _scan(stamp), (0.01 * k, 0.0, 0.0), (0.01 * k + 0.002, 0.5, 0.1),
                  time.time())
    return frame, (0.01 * k + 0.001, 0.5, 0.1)


def _recording(path) -> dict[str, list[bytes]]:
    from mcap.reader import make_reader

    by_topic: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            by_topic.setdefault(channel.topic, []).append(bytes(message.data))
    return by_topic


def test_with_only_a_recorder_up_the_agent_puts_no_pose_and_the_recording_has_them(tmp_path):
    from mrmap.deploy.mcap_replay import read_recording

    path = tmp_path / "run.mcap"
    matched_while_recording = []
    with recorder_on_peers(path) as (agent, viewer, recorder):
        # the agent's publishers and streams as robot_agent.agent.run_agent declares them
        pose_pub = agent.declare_publisher(keys.pose_key("default", "r0"))
        truth_pub = agent.declare_publisher(keys.truth_key("default", "r0"))
        raw = RawFrameStream(agent, "default", "r0")
        streams = ViewerStreams(ScanStream(agent, "default", "r0"), raw)
        publish = _Publish("r0", pose_pub, truth_pub, None, AgentResult("r0", "b0"), streams)
        assert until(lambda: raw.recorded)  # the recorder's token, declared last, is here
        for k in range(FRAMES):
            frame, pose = _frame(k)
            publish(frame, pose)
            publish.to_viewers(frame, pose)
            matched_while_recording.append(pose_pub.matching_status.matching
                                           or truth_pub.matching_status.matching)
            # each put recorded before the next frames: an agent's puts come ~0.8 s apart,
            # back to back they may fill the link's queue, which drops (best effort)
            assert until(lambda: recorder.counts.get("/mrmap/robot/r0/raw/scan", 0)
                         == raw.sent)
        streams.close()  # the frames held go out
        assert until(lambda: recorder.counts.get("/mrmap/robot/r0/raw/scan") == FRAMES)
        # a viewer asking for the pose stream itself gets the agent's puts again
        fleet = FleetSubscriptions(viewer, "default", ViewState(0), pose_stream=True)
        assert until(lambda: pose_pub.matching_status.matching)
        fleet.close()
    assert not any(matched_while_recording)
    recorded = _recording(path)
    frames = [_frame(k) for k in range(FRAMES)]
    assert recorded["/mrmap/robot/r0/pose"] == [
        encode(PoseStamped("r0", f.stamp, pose)) for f, pose in frames]
    assert recorded["/mrmap/robot/r0/truth"] == [
        encode(PoseStamped("r0", f.stamp, f.true_pose)) for f, _pose in frames]
    robot = read_recording(path)["r0"]  # what `mrmap replay FILE.mcap` reads
    assert [t for t, _p in robot.truth] == [f.stamp for f, _pose in frames]
    assert robot.odom_stamps == [f.stamp for f, _pose in frames]


def test_a_drivers_robot_has_its_pose_and_truth_keys_recorded():
    with recorder_on_peers() as (driver, _viewer, recorder):
        odom = driver.declare_publisher(keys.raw_odom_key("default", "r5"))
        pose = driver.declare_publisher(keys.pose_key("default", "r5"))
        truth = driver.declare_publisher(keys.truth_key("default", "r5"))
        other = driver.declare_publisher(keys.pose_key("default", "r0"))  # no driver's robot
        assert until(lambda: odom.matching_status.matching)
        assert not pose.matching_status.matching  # no driver's frame yet
        odom.put(encode(Odometry("r5", 1.0, (0.0, 0.0, 0.0))))
        assert until(lambda: pose.matching_status.matching and truth.matching_status.matching)
        pose.put(encode(PoseStamped("r5", 1.0, (1.0, 2.0, 0.0))))
        truth.put(encode(PoseStamped("r5", 1.0, (1.0, 2.0, 0.0))))
        assert until(lambda: recorder.counts.get("/mrmap/robot/r5/pose") == 1
                     and recorder.counts.get("/mrmap/robot/r5/truth") == 1)
        assert recorder.pose_key_robots == {"r5"} and not other.matching_status.matching


def test_an_older_agents_batches_without_poses_have_its_pose_keys_recorded():
    from mrmap.protocol.messages import RawFrames

    with recorder_on_peers() as (agent, _viewer, recorder):
        frames = agent.declare_publisher(keys.raw_frames_key("default", "r2"))
        pose = agent.declare_publisher(keys.pose_key("default", "r2"))
        assert until(lambda: frames.matching_status.matching)
        frames.put(encode(RawFrames("r2", (1.0,), ((0.0, 0.0, 0.0),), (_scan(1.0),),
                                    ((1.0, 0.0, 0.0),))))  # a batch with its poses
        assert until(lambda: recorder.counts.get("/mrmap/robot/r2/pose") == 1)
        assert not pose.matching_status.matching
        frames.put(encode(RawFrames("r2", (2.0,), ((0.0, 0.0, 0.0),), (_scan(2.0),))))
        assert until(lambda: pose.matching_status.matching)
        assert recorder.pose_key_robots == {"r2"}


@pytest.mark.parametrize("poses", ["registrations", "stream"])
def test_a_recording_viewer_asks_the_agents_for_no_pose_stream_unless_told(tmp_path, poses):
    # the whole viewer with a recording (run_viewer, as `mrmap view --record`): at its
    # default poses (registrations) the agent's pose publisher matches no subscriber once
    # the recorder's token is up (its subscriptions are declared before it); with
    # `--poses stream` it does
    import threading

    import zenoh

    from mrmap.deploy.distributed import free_port, member_conf
    from mrmap.deploy.viewer.process import ViewerConfig, run_viewer
    from mrmap.protocol.endpoints import zenoh_config_json

    port = free_port()
    agent = zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
        "peer", listen=[f"tcp/127.0.0.1:{port}"])))
    stop = threading.Event()
    config = ViewerConfig(http=None, foxglove=None, record=tmp_path / "run.mcap",
                          poses=poses)
    viewer = threading.Thread(target=run_viewer, args=(member_conf(port), config, stop),
                              daemon=True)
    try:
        pose_pub = agent.declare_publisher(keys.pose_key("default", "r0"))
        raw = RawFrameStream(agent, "default", "r0")
        viewer.start()
        assert until(lambda: raw.recorded, timeout_s=20.0)
        if poses == "stream":
            assert until(lambda: pose_pub.matching_status.matching)
        else:
            assert not pose_pub.matching_status.matching
        raw.close()
    finally:
        stop.set()
        viewer.join(20.0)
        agent.close()
    assert not viewer.is_alive()

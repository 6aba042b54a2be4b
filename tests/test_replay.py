"""The MuJoCo replay: the hand's physics wrapper, the classical controllers, the policy file,
and the `det replay` pass on a small sim log."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dettools import topics
from dettools.errors import InputError
from dettools.log import LogReader, messages
from dettools.replay import ReplayConfig, convention, drive, mount_share, palm_share, run
from dettools.replay.controllers import PI, FeedForward, Hold
from dettools.replay.hand import Hand, HandConfig, quat_yaw
from dettools.replay.policy import Actor, PolicyConfig, PolicyController, save_actor


@pytest.fixture(scope="module")
def hand():
    return Hand()


def test_quat_yaw_known_answers():
    for deg in (-170.0, -30.0, 0.0, 45.0, 179.0):
        h = np.radians(deg) / 2
        assert quat_yaw(np.array([np.cos(h), 0, 0, np.sin(h)])) == pytest.approx(deg, abs=1e-9)


def test_reset_settles_the_block_in_the_hand(hand):
    hand.reset()
    assert hand.yaw == 0.0 and not hand.dropped
    for _ in range(30):
        hand.step(hand.home)
    assert abs(hand.yaw) < 1.0 and not hand.dropped  # at rest it stays put
    assert len(hand.joints) == 24 and hand.n_actions == 20
    assert hand.model.opt.timestep == pytest.approx(1 / (30 * 17))  # one control step per frame


def test_controllers_turn_the_block_toward_a_held_target():
    bare = Hand(HandConfig(mount=False))  # the controllers alone, the wrist their only joint
    target = np.r_[np.zeros(10), np.full(50, 8.0)]  # then 1.7 s at +8 deg
    hold = drive(Hold(), bare, target)["yaw"]
    ff = drive(FeedForward(), bare, target)["yaw"]
    pi = drive(PI(), bare, target)
    assert abs(hold[-1]) < 1.0
    assert abs(ff[-1] - 8.0) < 3.0
    assert abs(pi["yaw"][-1] - 8.0) < 1.0 and pi["dropped_at"] is None  # the loop removes the offset
    assert palm_share(pi["yaw"], pi["palm"]) > 0.5  # the wrist did the turning


def test_the_mount_turns_the_block_past_the_wrists_reach(hand):
    """The wrist alone turns the block to about +17 deg at most; on the mount (replay.follow:
    the mount takes mount_share of the target) the same controller reaches 35 deg, the block
    riding the palm, and the mount's turn is most of it."""
    target = np.r_[np.zeros(10), np.linspace(0, 35, 40), np.full(40, 35.0)]
    bare = drive(PI(), Hand(HandConfig(mount=False)), target)
    mounted = drive(PI(), hand, target)
    assert bare["yaw"][-1] < 20.0
    assert abs(mounted["yaw"][-1] - 35.0) < 1.0 and mounted["dropped_at"] is None
    assert hand.mount_yaw == pytest.approx(mount_share(35.0), abs=1.0) and mount_share(35.0) > 25.0
    assert mount_share(0.0) == 0.0 and abs(mount_share(3.0)) < 0.5  # a small target: the wrist's alone


def test_the_replay_starts_where_the_target_starts(hand):
    """start_at: mount and wrist brought to the first target before the first step, so the
    first frame is on it (not at the settled pose, 20 deg off)."""
    target = 20.0 + 5.0 * np.sin(np.linspace(0, 3, 60))
    res = drive(PI(), hand, target)
    assert abs(res["yaw"][0] - target[0]) < 1.5 and np.sqrt(np.mean((res["yaw"][:30] - target[:30]) ** 2)) < 1.5


def test_the_convention_is_the_first_seconds_median():
    times = np.arange(90) * 33_333_333
    target = np.r_[np.full(31, 4.0), np.full(59, 30.0)]  # the whole stream's median would be 30
    assert convention(times, target) == 4.0


def test_in_hand_mode_holds_the_wrist_and_the_mount(hand):
    target = np.r_[np.zeros(5), np.full(30, 15.0)]
    free = drive(FeedForward(), Hand(HandConfig(mount=False)), target)
    held_hand = Hand(HandConfig(in_hand=True))
    held = drive(FeedForward(), held_hand, target)
    assert abs(free["palm"]).max() > 10.0 and abs(free["yaw"][-1] - 15.0) < 3.0  # the same command turns a free wrist
    assert abs(held["palm"]).max() < 0.5 and abs(held["yaw"][-1]) < 5.0  # the held one stays, and the block with it
    assert abs(held_hand.mount_yaw) < 0.1


def test_palm_share_known_answer():
    y = np.sin(np.linspace(0, 6, 100)) * 10
    assert palm_share(y, y) == pytest.approx(1.0)
    assert palm_share(y, 0.25 * y) == pytest.approx(0.25)
    assert palm_share(y, np.zeros(100)) == 0.0


def _policy(tmp_path, obs=73, act=20):
    p = tmp_path / "p.safetensors"
    torch.manual_seed(0)
    save_actor(Actor(obs, act, 16), PolicyConfig(hidden=16), p, {"command": "test"})
    return p


def test_replay_writes_one_state_per_frame_at_the_frame_times(sim_log, tmp_path):
    out = tmp_path / "r.mcap"
    res = run(sim_log, out, ReplayConfig(target=topics.IMU_ANGLE, controller="pi"))
    assert res["name"] == "imu" and res["frames"] == 100 and res["dropped_at"] is None
    with LogReader(out) as r:
        times = r.frame_times()
        t, a = r.angles(topics.robot_angle("imu"))
        ti, ai = r.angles(topics.IMU_ANGLE)
        states = [messages.decode_robot_state(m.data) for _, _, m in r.messages([topics.robot_state("imu")])]
        tfs = [m for _, _, m in r.messages([topics.robot_tf("imu")])]
        meta = next(ch for ch in r.summary.channels.values() if ch.topic == topics.robot_state("imu")).metadata
        joints = json.loads(meta["joints"])
    assert np.array_equal(t, times) and len(states) == len(tfs) == 100
    assert len(joints) == len(states[0].joint_positions) == 24
    target = np.interp(times, ti, ai)
    first = times <= times[0] + 1e9
    assert json.loads(meta["parameters"])["offset_deg"] == pytest.approx(np.median(target[first]), abs=1e-3)  # settled pose = the first second's median
    assert np.sqrt(np.mean((a - target) ** 2)) == pytest.approx(res["rmse_deg"])
    assert res["rmse_deg"] < np.sqrt(np.mean((target - np.median(target)) ** 2)) / 2  # it follows: a still hand scores twice this
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    ft = FrameTransforms()
    ft.ParseFromString(tfs[0].data)
    assert {x.parent_frame_id for x in ft.transforms} == {"world"} and "imu/object" in {x.child_frame_id for x in ft.transforms}


def test_replay_draws_the_hand_and_block_in_the_transforms_frames(sim_log, tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out = tmp_path / "r.mcap"
    run(sim_log, out, ReplayConfig(controller="hold"))
    with LogReader(out) as r:
        t0 = int(r.frame_times()[0])
        meta = r.channels()[topics.robot_scene("imu")].metadata
    with open(out, "rb") as f:  # the official reader and its protobuf decoder, as other tools read it
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        scenes = [(m, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topics.robot_scene("imu")])]
        tf = next(reader.iter_decoded_messages(topics=[topics.robot_tf("imu")])).decoded_message
    assert len(scenes) == 1 and meta["tool"] == "det replay"
    msg, scene = scenes[0]
    assert msg.log_time == t0 and len(msg.data) < 5_000_000
    frames = {x.child_frame_id for x in tf.transforms}
    ents = {e.frame_id: e for e in scene.entities}
    assert len(ents) == len(scene.entities) == len({e.id for e in scene.entities})  # one entity per body
    assert set(ents) <= frames and {"imu/object", "imu/robot0:palm", "imu/robot0:ffdistal"} <= set(ents)
    assert all(e.frame_locked and e.lifetime.ToNanoseconds() == 0 and e.timestamp.ToNanoseconds() == t0 for e in scene.entities)
    tris = [p for e in scene.entities for p in e.triangles]
    assert sum(len(p.indices) for p in tris) // 3 > 10_000  # the hand's meshes
    assert all(p.indices and len(p.indices) % 3 == 0 and max(p.indices) < len(p.points) for p in tris)
    assert all(c.size.x > 0 and c.size.y > 0 and c.size.z > 0 for e in scene.entities for c in e.cubes)
    assert not any(e.cylinders for e in scene.entities)  # the capsules are all collision geoms: not drawn twice
    (block,) = ents["imu/object"].triangles  # the 5 cm block, one colour per face (its texture's)
    pts = np.array([(q.x, q.y, q.z) for q in block.points])
    assert np.allclose(pts.max(0) - pts.min(0), 0.05) and len(block.indices) == 36
    assert len({(c.r, c.g, c.b) for c in block.colors}) == 6


def test_replay_refuses_a_missing_target_and_leaves_nothing(sim_log, tmp_path):
    with pytest.raises(InputError, match="no /angle/diffusion to replay"):
        run(sim_log, tmp_path / "x.mcap", ReplayConfig(target="/angle/diffusion", controller="hold"))
    assert not (tmp_path / "x.mcap").exists()


def test_policy_file_with_the_wrong_shapes_is_refused(sim_log, tmp_path):
    wrong = _policy(tmp_path, obs=10)
    with pytest.raises(InputError, match="expects 10 observations"):
        run(sim_log, tmp_path / "x.mcap", ReplayConfig(controller="policy", policy=str(wrong)))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"nonsense")
    with pytest.raises(InputError, match="bad.safetensors"):
        PolicyController(bad)
    assert not (tmp_path / "x.mcap").exists()


def test_a_policy_file_replays(sim_log, tmp_path):
    p = _policy(tmp_path)
    res = run(sim_log, tmp_path / "r.mcap", ReplayConfig(controller="policy", policy=str(p)))
    assert res["frames"] == 100 and np.isfinite(res["rmse_deg"])


def test_train_policy_writes_an_actor_that_replays(tmp_path):
    from dettools.replay.policy import load_actor, train_policy

    out = tmp_path / "pol.safetensors"
    meta = train_policy(out, PolicyConfig(hidden=16, episode_s=1.0), timesteps=64, envs=1, command="test")
    actor, cfg, extra = load_actor(out)
    assert cfg.hidden == 16 and extra["command"] == "test" and meta["timesteps"] == 64
    res = drive(PolicyController(out), Hand(), np.zeros(10))
    assert res["yaw"].shape == (10,) and np.isfinite(res["yaw"]).all()


@pytest.mark.node
def test_replayed_log_reads_in_mcap_core(sim_log, tmp_path):
    from tests.test_node_reader import read_ts  # fails, not skips, without Node.js

    out = tmp_path / "r.mcap"
    run(sim_log, out, ReplayConfig(controller="feed-forward"))
    d = read_ts(out)
    ch = {c["topic"]: c for c in d["channels"]}
    tf, st, ang = ch[topics.robot_tf("imu")], ch[topics.robot_state("imu")], ch[topics.robot_angle("imu")]
    assert tf["schemaName"] == "foxglove.FrameTransforms" and tf["messageCount"] == tf["decodedCount"] == 100
    assert st["messageCount"] == st["decodedCount"] == 100 and ang["decodedCount"] == 100
    first = d["decoded"][topics.robot_tf("imu")]["transforms"][0]
    assert first["parent_frame_id"] == "world" and first["child_frame_id"].startswith("imu/")
    sc = ch[topics.robot_scene("imu")]
    assert sc["schemaName"] == "foxglove.SceneUpdate" and sc["messageCount"] == sc["decodedCount"] == 1
    ents = d["decoded"][topics.robot_scene("imu")]["entities"]
    assert all(e["frame_locked"] for e in ents) and "imu/object" in {e["frame_id"] for e in ents}

"""rosbridge JSON conversions (drivers/rosbridge/ros_json.py): both ROS dialects, bad input, frames."""

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gs_drivers.rosbridge.ros_json import (
    MessageError,
    OdomSample,
    odom_sample_from_ros,
    odom_to_ros,
    quaternion_from_yaw,
    sample_world_from_odom,
    stamp_s_from_ros,
    twist_from_ros,
    twist_to_ros,
    yaw_from_quaternion,
)

SAMPLE = OdomSample(1718000000.123456717, 0.4263, 0.0039, 0.0209, 0.15, 0.0, 0.0126)


@pytest.mark.parametrize("flavor,keys", [("ros2", ("sec", "nanosec")), ("ros1", ("secs", "nsecs"))])
def test_odometry_round_trips_through_json_in_both_ros_dialects(flavor, keys):
    msg = json.loads(json.dumps(odom_to_ros(SAMPLE, flavor, seq=7)))
    assert set(msg["header"]["stamp"]) == set(keys)
    assert ("seq" in msg["header"]) == (flavor == "ros1")
    back = odom_sample_from_ros(msg)
    assert back.stamp_s == pytest.approx(SAMPLE.stamp_s, abs=1e-6)
    assert (back.x_m, back.y_m, back.vx_m_s, back.omega_rad_s) == pytest.approx(
        (SAMPLE.x_m, SAMPLE.y_m, SAMPLE.vx_m_s, SAMPLE.omega_rad_s)
    )
    assert back.yaw_rad == pytest.approx(SAMPLE.yaw_rad)
    assert back.child_frame_id == "base_footprint"


def test_stamps_in_either_dialect_give_the_same_seconds():
    assert stamp_s_from_ros({"sec": 10, "nanosec": 500_000_000}) == stamp_s_from_ros({"secs": 10, "nsecs": 5e8}) == 10.5


@pytest.mark.parametrize(
    "stamp", [{"sec": "10", "nanosec": 0}, {"sec": None, "nanosec": 0}, {"t": 1}, [1, 2], {"secs": True, "nsecs": 0}]
)
def test_a_bad_stamp_is_rejected_with_reason_bad_stamp(stamp):
    with pytest.raises(MessageError) as err:
        stamp_s_from_ros(stamp)
    assert err.value.reason == "bad_stamp"


def test_null_fields_which_rosbridge_sends_for_nan_are_rejected_as_not_finite():
    msg = odom_to_ros(SAMPLE)
    msg["pose"]["pose"]["position"]["x"] = None
    with pytest.raises(MessageError) as err:
        odom_sample_from_ros(msg)
    assert err.value.reason == "not_finite"


@pytest.mark.parametrize(
    "mutate",
    [
        lambda m: m["twist"]["twist"]["linear"].update(x="fast"),
        lambda m: m.pop("pose"),
        lambda m: m["pose"].update(pose=[1, 2, 3]),
        lambda m: m["twist"]["twist"]["angular"].update(z=True),
    ],
)
def test_missing_or_wrongly_typed_fields_are_rejected_as_bad_msg(mutate):
    msg = odom_to_ros(SAMPLE)
    mutate(msg)
    with pytest.raises(MessageError) as err:
        odom_sample_from_ros(msg)
    assert err.value.reason == "bad_msg"


@given(st.floats(-math.pi + 1e-6, math.pi - 1e-6))
def test_yaw_survives_a_quaternion_round_trip(yaw):
    assert yaw_from_quaternion(quaternion_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-9)


def test_a_rotated_odom_frame_rotates_and_shifts_the_pose_and_keeps_the_twist_in_the_body():
    s = OdomSample(1.0, 1.0, 0.0, 0.0, 0.2, 0.0, 0.1)
    w = sample_world_from_odom(s, (2.0, 3.0, math.pi / 2))
    assert (w.x_m, w.y_m, w.yaw_rad) == pytest.approx((2.0, 4.0, math.pi / 2))
    assert (w.vx_body_m_s, w.vy_body_m_s, w.omega_rad_s) == (0.2, 0.0, 0.1)


def test_a_twist_published_in_the_odom_frame_is_rotated_into_the_body_frame():
    s = OdomSample(1.0, 0.0, 0.0, math.pi / 2, 0.0, 0.2, 0.0)  # heading +y, moving +y in odom
    w = sample_world_from_odom(s, (0.0, 0.0, 0.0), twist_frame="odom")
    assert (w.vx_body_m_s, w.vy_body_m_s) == pytest.approx((0.2, 0.0))


@pytest.mark.parametrize(
    "ros_type", ["geometry_msgs/Twist", "geometry_msgs/TwistStamped", "geometry_msgs/msg/TwistStamped"]
)
def test_cmd_vel_round_trips_as_twist_or_twist_stamped(ros_type):
    msg = twist_to_ros(0.12, -0.4, ros_type, stamp_s=5.0)
    assert ("header" in msg) == ros_type.endswith("Stamped")
    assert twist_from_ros(msg, ros_type) == (0.12, -0.4)

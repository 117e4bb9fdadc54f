"""Field paths and command messages of the common interfaces (mcem_ros.interfaces.standard)."""
from __future__ import annotations

import math

import pytest
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from mcem_ros.interfaces.standard import (
    RESET_TYPES,
    SOURCE_TYPES,
    FieldMissing,
    command_out,
    euler,
    field_path,
    message_class,
    reset_service_class,
    type_name,
)


def _joints(names, position, velocity=(), effort=()):
    m = JointState()
    m.name, m.position, m.velocity, m.effort = list(names), list(position), list(velocity), list(effort)
    return m


def test_joint_state_is_read_by_joint_name_whatever_the_order_of_name():
    p = field_path("state[0]", "position[hinge]", JointState)
    assert p.read(_joints(["slider", "hinge"], [1.0, 2.0])) == 2.0
    assert p.read(_joints(["hinge", "slider"], [3.0, 4.0])) == 3.0
    assert field_path("state[1]", "velocity[1]", JointState).read(_joints(["a", "b"], [0, 0], [5, 6])) == 6.0


def test_a_joint_the_message_lacks_is_named_with_the_joints_it_has():
    p = field_path("state[0]", "position[elbow]", JointState)
    with pytest.raises(FieldMissing, match=r"no joint 'elbow' in name\[\] \(the message has: slider, hinge\)"):
        p.read(_joints(["slider", "hinge"], [1.0, 2.0]))
    with pytest.raises(FieldMissing, match=r"0 value\(s\) for 2 joint names"):
        field_path("state[0]", "effort[hinge]", JointState).read(_joints(["slider", "hinge"], [1.0, 2.0]))


def test_quaternions_give_roll_pitch_yaw():
    m = Odometry()
    yaw = 0.7
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    assert field_path("s", "pose.pose.orientation.yaw", Odometry).read(m) == pytest.approx(yaw)
    assert field_path("s", "pose.pose.orientation.w", Odometry).read(m) == pytest.approx(math.cos(yaw / 2))
    imu = Imu()
    pitch = -0.3
    imu.orientation.y, imu.orientation.w = math.sin(pitch / 2), math.cos(pitch / 2)
    roll_, pitch_, yaw_ = euler(imu.orientation)
    assert (roll_, pitch_, yaw_) == pytest.approx((0.0, pitch, 0.0))
    assert field_path("s", "orientation.pitch", Imu).read(imu) == pytest.approx(pitch)


@pytest.mark.parametrize("cls, path, value", [
    (Imu, "angular_velocity.z", 0.0), (Imu, "linear_acceleration.x", 0.0),
    (Odometry, "twist.twist.linear.x", 0.0), (PoseStamped, "pose.position.y", 0.0),
    (TwistStamped, "twist.angular.z", 0.0), (Odometry, "pose.covariance[35]", 0.0),
])
def test_every_source_type_reads_its_fields(cls, path, value):
    assert field_path("s", path, cls).read(cls()) == value


def test_float64_multi_array_by_index():
    m = Float64MultiArray(data=[1.0, 2.0])
    assert field_path("s", "data[1]", Float64MultiArray).read(m) == 2.0
    with pytest.raises(FieldMissing, match="the message has 2 value"):
        field_path("s", "data[2]", Float64MultiArray).read(m)


@pytest.mark.parametrize("cls, path, what", [
    (Odometry, "pose.x", "nav_msgs/msg/Odometry has no field 'x' there (fields: pose, covariance)"),
    (Odometry, "pose.pose", "names a message, not a number"),
    (Odometry, "pose.covariance", "is an array: give an index"),
    (JointState, "position[hinge].x", "has no field 'x'"),
    (Imu, "orientation[0]", "'orientation' is not an array"),
    (Imu, "angular_velocity.x y", "is not a field name"),
    (Float64MultiArray, "data[first]", "must be a whole number"),
    (JointState, "", "expected a field path"),
])
def test_a_path_the_type_does_not_have_is_one_line_at_configuration(cls, path, what):
    with pytest.raises(ValueError) as err:
        field_path("state[2]", path, cls)
    assert str(err.value).startswith("state[2]") and what in str(err.value)


def test_message_types_are_named_as_ros_names_them():
    assert message_class("joints.type", "sensor_msgs/msg/JointState", ("sensor_msgs/msg/JointState",)) is JointState
    assert message_class("joints.type", "sensor_msgs/JointState", ("sensor_msgs/msg/JointState",)) is JointState
    with pytest.raises(ValueError, match="joints.type = 'sensor_msgs/msg/LaserScan': allowed: sensor_msgs/msg/JointState"):
        message_class("joints.type", "sensor_msgs/msg/LaserScan", ("sensor_msgs/msg/JointState",))


def test_commands_fill_their_messages():
    arr = command_out("command", "std_msgs/msg/Float64MultiArray", 2, [], [], "positions", 0.1)
    assert list(arr.make([1.0, -2.0], 0).data) == [1.0, -2.0]
    tw = command_out("command", "geometry_msgs/msg/Twist", 2, ["linear.x", "angular.z"], [], "positions", 0.1)
    m = tw.make([0.5, -0.25], 0)
    assert isinstance(m, Twist) and (m.linear.x, m.angular.z, m.linear.y) == (0.5, -0.25, 0.0)
    st = command_out("command", "geometry_msgs/TwistStamped", 1, ["angular.z"], [], "positions", 0.1)
    m = st.make([0.3], 1_500_000_000)
    assert m.twist.angular.z == 0.3 and (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
    jt = command_out("command", "trajectory_msgs/msg/JointTrajectory", 2, [], ["a", "b"], "effort", 0.25)
    m = jt.make([1.0, 2.0], 0)
    assert isinstance(m, JointTrajectory) and m.joint_names == ["a", "b"] and len(m.points) == 1
    assert list(m.points[0].effort) == [1.0, 2.0] and m.points[0].time_from_start.nanosec == 250_000_000


@pytest.mark.parametrize("type_, fields, joints, what", [
    ("geometry_msgs/msg/Twist", ["linear.x"], [], "needs one field per output (2)"),
    ("geometry_msgs/msg/Twist", ["linear.x", "linear.x"], [], "a field is named twice"),
    ("geometry_msgs/msg/Twist", ["linear.q", "angular.z"], [], "has no field 'q'"),
    ("trajectory_msgs/msg/JointTrajectory", [], ["a"], "needs 2 distinct joint names"),
    ("sensor_msgs/msg/JointState", [], [], "command.type = 'sensor_msgs/msg/JointState': allowed"),
])
def test_a_bad_command_is_one_line_naming_the_field(type_, fields, joints, what):
    with pytest.raises(ValueError, match=r"^command") as err:
        command_out("command", type_, 2, fields, joints, "positions", 0.1)
    assert what in str(err.value)


def test_reset_services():
    cls, read = reset_service_class("reset.type", "std_srvs/srv/Trigger")
    resp = cls.Response(success=False, message="busy")
    assert read(resp) == (False, "busy")
    assert reset_service_class("reset.type", "std_srvs/Empty")[1] is None
    with pytest.raises(ValueError, match="reset.type = 'std_srvs/srv/SetBool': allowed"):
        reset_service_class("reset.type", "std_srvs/srv/SetBool")


def test_type_name_is_the_full_name_of_a_message_or_a_service_class():
    """check-driver compares the graph's types with these names: a reset service's is its srv name."""
    assert [type_name(message_class("t", n, SOURCE_TYPES)) for n in SOURCE_TYPES] == list(SOURCE_TYPES)
    assert [type_name(reset_service_class("t", n)[0]) for n in RESET_TYPES] == list(RESET_TYPES)

"""The config-only driver's rules (mcem_ros.control.topics) on a given clock: assembling x from
sources of different rates, stale sources, settling after a reset, driving home."""
from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from mcem_ros.control.preflight import Need
from mcem_ros.control.topics import (Element, Settle, SourceSpec, StateAssembler, controller_reset_timeout,
                                     home_command, home_law, topics_needs)
from mcem_ros.interfaces.standard import field_path

S = 1_000_000_000


def _assembler(max_age=0.1, stamp="header"):
    sources = [SourceSpec("joints", "/joint_states", JointState, max_age, stamp),
               SourceSpec("imu", "/imu", Imu, max_age, stamp)]
    elements = [Element("joints", field_path("s", "position[hinge]", JointState)),
                Element("imu", field_path("s", "angular_velocity.z", Imu))]
    return StateAssembler(sources, elements)


def _js(v):
    m = JointState()
    m.name, m.position = ["hinge"], [v]
    return m


def _imu(w):
    m = Imu()
    m.angular_velocity.z = w
    return m


def test_a_state_needs_every_source_and_names_the_missing_one():
    a = _assembler()
    a.on_message("joints", _js(1.0), 10 * S, 10 * S)
    take = a.take(10 * S)
    assert take.x is None and take.problem == "no message yet from source imu (/imu)"


def test_sources_of_different_rates_give_the_newest_of_each_and_only_new_states():
    a = _assembler(max_age=0.5)
    a.on_message("joints", _js(1.0), 10 * S, 10 * S)
    a.on_message("imu", _imu(0.1), 10 * S, 10 * S)
    a.on_message("imu", _imu(0.2), 10 * S + 1, 10 * S + 1)
    assert a.take(10 * S + 2).x.tolist() == [1.0, 0.2]
    assert a.take(10 * S + 3).x is None and a.take(10 * S + 3).problem == ""  # nothing new: no state
    a.on_message("imu", _imu(0.3), 10 * S + 4, 10 * S + 4)  # the slower source's value is held
    assert a.take(10 * S + 5).x.tolist() == [1.0, 0.3]


def test_a_source_older_than_its_max_age_is_a_stale_state_naming_it():
    a = _assembler(max_age=0.1)
    a.on_message("joints", _js(1.0), 10 * S, 10 * S)
    a.on_message("imu", _imu(0.1), 10 * S + S // 2, 10 * S + S // 2)
    take = a.take(10 * S + S // 2)
    assert take.x is None
    assert take.problem == "stale state: source joints (/joint_states): newest message 0.5 s old > max_age 0.1 s"


def test_the_age_is_the_header_stamp_where_there_is_one_else_the_arrival():
    a = _assembler(max_age=0.1)
    a.on_message("joints", _js(1.0), 10 * S, 9 * S)  # stamped a second before it arrived
    a.on_message("imu", _imu(0.1), 10 * S, 0)  # no header stamp: its arrival
    assert "source joints" in a.take(10 * S).problem
    b = _assembler(max_age=0.1, stamp="arrival")
    b.on_message("joints", _js(1.0), 10 * S, 9 * S)
    b.on_message("imu", _imu(0.1), 10 * S, 0)
    assert b.take(10 * S).x is not None


def test_a_header_stamped_by_another_clock_is_named():
    a = _assembler(max_age=0.1)
    a.on_message("joints", _js(1.0), 1_700_000_000 * S, 12 * S)  # sim time against wall time
    a.on_message("imu", _imu(0.1), 1_700_000_000 * S, 0)
    assert "stamped by another clock" in a.take(1_700_000_000 * S).problem
    assert "set joints.stamp: arrival" in a.take(1_700_000_000 * S).problem


def test_a_missing_joint_is_named_with_its_source():
    a = _assembler(max_age=1.0)
    m = JointState()
    m.name, m.position = ["slider"], [0.0]
    a.on_message("joints", m, 10 * S, 10 * S)
    a.on_message("imu", _imu(0.1), 10 * S, 10 * S)
    problem = a.take(10 * S).problem
    assert problem.startswith("source joints (/joint_states): 'position[hinge]': no joint 'hinge'")


def test_settle_none_box_still():
    s = Settle("none", timeout=1.0)
    s.begin(0.0)
    assert s.on_state(np.array([5.0]), 0.1)
    box = Settle("box", box=[-0.1, 0.1, -1, 1], timeout=1.0)
    box.begin(0.0)
    assert not box.on_state(np.array([0.2, 0.0]), 0.1) and box.on_state(np.array([0.05, 0.5]), 0.2)
    still = Settle("still", still_time=0.5, tolerance=[0.01], timeout=2.0)
    still.begin(0.0)
    assert not still.on_state(np.array([0.0]), 0.0)
    assert not still.on_state(np.array([0.005]), 0.4)  # still, but not yet for 0.5 s
    assert not still.on_state(np.array([0.1]), 0.5)  # moved: the clock starts again
    assert not still.on_state(np.array([0.1]), 0.9)
    assert still.on_state(np.array([0.105]), 1.0)
    assert not still.timed_out(2.0) and still.timed_out(2.01)


def test_the_home_law_drives_toward_home_within_the_limits():
    law = home_law("reset", [0.0, 0.0], [2.0, 1.0], [], 2, np.array([-1.0]), np.array([1.0]))
    assert law(np.array([0.1, 0.0])).tolist() == pytest.approx([-0.2])
    assert law(np.array([-5.0, 0.0])).tolist() == [1.0]  # clipped
    with pytest.raises(ValueError, match=r"reset.home_gain: expected 1 x 2 = 2 values"):
        home_law("reset", [0.0, 0.0], [2.0], [], 2, np.array([-1.0]), np.array([1.0]))
    with pytest.raises(ValueError, match=r"reset.home = \[0.0\]: expected 2 values"):
        home_law("reset", [0.0], [], [], 2, np.array([-1.0]), np.array([1.0]))


def test_driving_home_stops_on_a_stale_source():
    law = home_law("reset", [0.0, 0.0], [2.0, 0.0], [], 2, np.array([-1.0]), np.array([1.0]))
    safe = np.array([0.0])
    a = _assembler(max_age=0.1)
    a.on_message("joints", _js(0.4), 10 * S, 10 * S)
    a.on_message("imu", _imu(0.0), 10 * S, 10 * S)
    assert home_command(law, a.take(10 * S), a.newest(), safe).tolist() == [-0.8]
    # no new message yet: the newest pose, still fresh, is driven on
    assert home_command(law, a.take(10 * S + S // 20), a.newest(), safe).tolist() == [-0.8]
    # the odometry stopped: never a drive on the frozen pose
    stale = a.take(11 * S)
    assert stale.problem.startswith("stale state") and home_command(law, stale, a.newest(), safe).tolist() == [0.0]


def test_what_the_robot_must_offer_before_a_run():
    params = {"sources": ["odom", "imu"], "odom.topic": "odom", "imu.topic": "/imu",
              "command.topic": "cmd_vel", "reset.kind": "service", "reset.service": "/reset_pose"}
    assert topics_needs(params, "/robot1") == [
        Need("publisher", "/robot1/odom"), Need("publisher", "/imu"), Need("subscription", "/robot1/cmd_vel"),
        Need("service", "/reset_pose")]
    assert Need("service", "/reset_pose") not in topics_needs(dict(params, **{"reset.kind": "operator"}), "")


def test_the_controller_waits_for_the_drivers_reset():
    assert controller_reset_timeout({"reset.timeout": 20.0}) == 25.0
    assert controller_reset_timeout({}) == 15.0
    assert controller_reset_timeout({"reset.kind": "operator"}) == 3600.0
    assert controller_reset_timeout({"reset.timeout": "x"}) == 15.0


def test_odometry_yaw_element():
    a = StateAssembler([SourceSpec("odom", "/odom", Odometry, 1.0)],
                       [Element("odom", field_path("s", "pose.pose.orientation.yaw", Odometry))])
    m = Odometry()
    m.pose.pose.orientation.w = 1.0
    a.on_message("odom", m, 5 * S, 5 * S)
    assert a.take(5 * S).x.tolist() == [0.0]

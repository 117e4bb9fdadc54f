"""A robot driver written from docs/robot.md alone, as a user without the package's helpers
would write it: plain rclpy and the mcem_msgs types, nothing of mcem_ros (the tests' own spin
loop aside).

The "robot" is a cart: x = [position, velocity], u = force, 0.1 s per step, a little noise;
it starts at position 1 and the reward of a state is exp(-position^2). ``--broken KIND``
breaks one contract item the way a first driver often does:

  no_reset_reward   no reward for the reset state
  command_latched   `command` subscribed transient local
  repeated_stamps   every state carries the same stamp
  nan               NaN in every state
  wrong_dim         one value too many in x
  reset_hangs       `reset` never answers
  reset_fails       `reset` answers success: false

and the variants a preflight must judge as the run does (test_driver_variants.py):

  ignores_safe      lockstep, but a command with safe: true does not step the cart
  no_reason         a terminal state without a reason
  late_reward       each reward 50 ms after its state
  reset_stamp       the reset answer's state stamp is not on any state: the first state
                    published carries a later one
  slow_reset        `reset` takes 0.7 s (the variants' reset_timeout is 1 s)
  negative_terminal the terminal state's reward is -1
  foreign_run       answers resets (and stamps its states and rewards) with another run id
  terminal_reset    every state is terminal, the reset state too
  reward_best_effort `reward` published best effort
  dies              the process ends after 30 commands, mid-episode
"""
from __future__ import annotations

import argparse
import os
import signal
import time

import numpy as np
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from mcem_msgs.msg import CommandVector, Reward, StateVector
from mcem_msgs.srv import ResetEpisode
from ros_peer import spin_until_stopped

BROKEN = ("", "no_reset_reward", "command_latched", "repeated_stamps", "nan", "wrong_dim",
          "reset_hangs", "reset_fails", "ignores_safe", "no_reason", "late_reward", "reset_stamp",
          "slow_reset", "negative_terminal", "foreign_run", "terminal_reset", "reward_best_effort", "dies")
#: the run id a foreign_run driver answers with
FOREIGN = "someotherrun"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--broken", default="", choices=BROKEN)
    ap.add_argument("--ns", default="")
    ap.add_argument("--realtime", type=float, default=0.0, help="publish at this rate [Hz] (0: lockstep)")
    ap.add_argument("--horizon", type=int, default=200, help="terminal after this many steps")
    ap.add_argument("--name", default="my_robot_driver", help="the node's name")
    args, ros_args = ap.parse_known_args()
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)

    def stop(*_: object) -> None:
        raise KeyboardInterrupt  # also out of a reset that hangs
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, stop)
    node = rclpy.create_node(args.name, namespace=args.ns or "/")
    reliable = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
    state_pub = node.create_publisher(StateVector, "state", reliable)
    reward_pub = node.create_publisher(Reward, "reward", QoSProfile(
        depth=10, reliability=QoSReliabilityPolicy.BEST_EFFORT) if args.broken == "reward_best_effort" else reliable)
    run_id = FOREIGN if args.broken == "foreign_run" else ""
    late: list = []  # late_reward: (due, message)
    cmd_qos = reliable
    if args.broken == "command_latched":
        cmd_qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                             durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    robot = {"x": None, "t": 0, "u": 0.0, "rng": np.random.default_rng(0), "last": 0}

    def stamp() -> int:
        if args.broken == "repeated_stamps" and robot["last"]:
            return robot["last"]
        robot["last"] = max(node.get_clock().now().nanoseconds, robot["last"] + 1)
        return robot["last"]

    def publish() -> StateVector:
        x, t = robot["x"], robot["t"]
        terminal = bool(abs(x[0]) > 5.0 or t >= args.horizon) or args.broken == "terminal_reset"
        m = StateVector(terminal=terminal, reason=("diverged" if abs(x[0]) > 5.0 else "time limit")
                        if terminal and args.broken != "no_reason" else "", run_id=run_id)
        values = list(x) + ([0.0] if args.broken == "wrong_dim" else [])
        m.x = [float("nan")] * len(values) if args.broken == "nan" else [float(v) for v in values]
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp(), 1_000_000_000)
        m.header.frame_id = "cart"
        state_pub.publish(m)
        r = -1.0 if terminal and args.broken == "negative_terminal" else float(np.exp(-x[0] ** 2))
        reward = Reward(header=m.header, reward=r, native=float("nan"), run_id=run_id)
        if args.broken == "late_reward":
            late.append((time.monotonic() + 0.05, reward))
        elif not (t == 0 and args.broken == "no_reset_reward"):
            reward_pub.publish(reward)
        return m

    def step(u: float) -> None:
        x = robot["x"]
        if x is None or publish_terminal():
            return
        w = robot["rng"].normal(0.0, 0.01, 2)
        robot["x"] = np.array([x[0] + 0.1 * x[1], x[1] + 0.1 * float(np.clip(u, -10, 10))]) + w
        robot["t"] += 1
        publish()

    def publish_terminal() -> bool:
        x = robot["x"]
        return bool(abs(x[0]) > 5.0 or robot["t"] >= args.horizon)

    def on_reset(req: ResetEpisode.Request, resp: ResetEpisode.Response) -> ResetEpisode.Response:
        if args.broken == "reset_hangs":
            while True:
                time.sleep(0.1)
        if args.broken == "slow_reset":
            time.sleep(0.7)
        if args.broken == "reset_fails":
            resp.success, resp.message = False, "the cart is not on its rails"
            return resp
        robot["rng"] = np.random.default_rng([int(req.run_seed), int(req.episode_id)])
        robot["x"] = np.array([1.0 + robot["rng"].normal(0.0, 0.05), 0.0])
        robot["t"], robot["u"] = 0, 0.0
        resp.state, resp.success, resp.message = publish(), True, "started"
        resp.run_id = run_id
        if args.broken == "reset_stamp":  # the answer names a stamp no published state has
            resp.state.header.stamp.sec, resp.state.header.stamp.nanosec = divmod(robot["last"] - 1, 1_000_000_000)
        return resp

    def on_command(m: CommandVector) -> None:
        if m.safe and args.broken == "ignores_safe":
            return
        robot["commands"] = robot.get("commands", 0) + 1
        if args.broken == "dies" and robot["commands"] >= 30:
            os._exit(1)
        if args.realtime:
            robot["u"] = float(m.u[0])
        else:
            step(float(m.u[0]))

    node.create_service(ResetEpisode, "reset", on_reset)
    node.create_subscription(CommandVector, "command", on_command, cmd_qos)
    if args.realtime:
        node.create_timer(1.0 / args.realtime, lambda: robot["x"] is not None and step(robot["u"]))
    if args.broken == "late_reward":
        def send_late() -> None:
            while late and late[0][0] <= time.monotonic():
                reward_pub.publish(late.pop(0)[1])
        node.create_timer(0.01, send_late)
    print("driver ready", flush=True)
    spin_until_stopped(node)


if __name__ == "__main__":
    main()

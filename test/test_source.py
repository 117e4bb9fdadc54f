"""LearnerSource: only the run's learner's assignments are taken, on a fake graph without DDS."""
from __future__ import annotations

import pytest

from mcem_ros.control.source import UNKNOWN, LearnerSource, check_learner_name, gid_bytes

L1, L2, FOREIGN = b"\x01" * 16, b"\x02" * 16, b"\x09" * 16


def graph(*pubs):
    return lambda: list(pubs)


def test_the_learners_endpoint_is_taken_and_pinned():
    s = LearnerSource("/learner")
    taken, lines = s.offer(list(L1), "a0", 0.0, graph(("/learner", L1)))
    assert taken == ["a0"] and lines == [] and s.pinned == L1
    # the pinned endpoint needs no graph query
    assert s.offer(L1, "a1", 0.1, lambda: pytest.fail("graph queried"))[0] == ["a1"]


@pytest.mark.parametrize("gid", [FOREIGN, L1 + b"\0" * 8])
def test_a_publisher_of_another_node_is_refused_naming_it(gid):
    s = LearnerSource("/learner")
    s.offer(L1, "a0", 0.0, graph(("/learner", L1)))
    if gid == FOREIGN:
        taken, lines = s.offer(gid, "x", 1.0, graph(("/learner", L1), ("/policy_injector", FOREIGN)))
        assert taken == [] and s.refused == 1
        assert lines == ["policy refused: published by /policy_injector, not by the run's learner "
                         "/learner; only the run's learner /learner is followed"]
    else:  # the same GID padded to another storage size is the same endpoint
        assert s.offer(gid, "a1", 1.0, graph(("/learner", L1)))[0] == ["a1"]


def test_refusals_are_rate_limited_with_counts():
    s = LearnerSource("/learner")
    g = graph(("/learner", L1), ("/x", FOREIGN))
    lines = [s.offer(FOREIGN, "x", t, g)[1] for t in (0.0, 1.0, 2.0, 11.0)]
    assert [len(x) for x in lines] == [1, 0, 0, 1] and "(3 since the last line, 4 in all)" in lines[3][0]
    assert s.refused == 4


def test_a_publisher_the_graph_does_not_know_yet_is_held_then_judged():
    s = LearnerSource("/learner", wait=5.0)
    assert s.offer(L1, "a0", 0.0, graph()) == ([], [])  # discovery lags behind the data
    assert s.poll(1.0, graph((UNKNOWN, L1))) == ([], [])  # ... and the node's name
    assert s.poll(2.0, graph(("/learner", L1)))[0] == ["a0"]
    # one that never shows up is refused after `wait`
    s.offer(FOREIGN, "x", 3.0, graph(("/learner", L1)))
    assert s.poll(7.9, graph(("/learner", L1)))[0] == [] and s.held
    taken, lines = s.poll(8.1, graph(("/learner", L1)))
    assert taken == [] and not s.held and "not on the ROS graph yet" in lines[0]


def test_a_controller_holds_only_the_latest_assignment():
    s = LearnerSource("/learner", keep=1)
    s.offer(FOREIGN, "x", 0.0, graph())
    s.offer(L1, "a0", 0.1, graph())
    assert len(s.held) == 1 and s.poll(0.2, graph(("/learner", L1)))[0] == ["a0"]


def test_a_second_endpoint_with_the_learners_name_is_not_followed_while_the_first_lives():
    s = LearnerSource("/learner", wait=30.0)
    s.offer(L1, "a0", 0.0, graph(("/learner", L1)))
    both = graph(("/learner", L1), ("/learner", L2))
    assert s.offer(L2, "evil", 1.0, both) == ([], [])  # held: perhaps L1 died (SIGKILL)
    assert s.offer(L1, "a1", 2.0, both)[0] == ["a1"]  # the first one goes on
    taken, lines = s.poll(31.5, both)
    assert taken == [] and "a second endpoint claims to be /learner" in lines[0]


def test_the_restarted_learner_is_followed_once_the_old_endpoint_is_gone():
    s = LearnerSource("/learner")
    s.offer(L1, "a0", 0.0, graph(("/learner", L1)))
    both = graph(("/learner", L1), ("/learner", L2))
    assert s.offer(L2, "b0", 1.0, both) == ([], [])  # the killed one is still on the graph
    taken, lines = s.poll(5.0, graph(("/learner", L2)))  # its lease ran out
    assert taken == ["b0"] and s.pinned == L2 and "the run's learner restarted" in lines[0]
    assert s.offer(L1, "old", 6.0, graph(("/learner", L2)))[0] == []  # never again


def test_of_two_endpoints_claiming_the_name_the_one_sending_this_runs_messages_is_followed():
    """Two endpoints named /learner from the start (two runs on one domain: the other run's
    messages never reach judging, see ``ours``): the first to send this run's messages is
    followed; a second that sends them too (a copied run id) is held, then refused."""
    s = LearnerSource("/learner", wait=1.0)
    both = graph(("/learner", L1), ("/learner", L2))
    assert s.offer(L1, "a", 0.0, both) == (["a"], []) and s.pinned == L1
    assert s.offer(L2, "b", 0.5, both) == ([], [])
    taken, lines = s.poll(2.0, both)
    assert taken == [] and "refused" in lines[0]
    ambiguous = LearnerSource("/learner", wait=1.0)
    ambiguous.senders.add(L2.rstrip(b"\0"))  # L2 sent this run's messages before its name was known
    assert ambiguous.offer(L1, "a", 0.0, both) == ([], [])
    taken, lines = ambiguous.poll(2.0, both)
    assert taken == [] and "2 endpoints claim to be /learner and send this run's messages" in lines[0]


def test_fleets_and_namespaced_learners():
    s = LearnerSource("/fleet/learner")
    assert s.offer(L1, "a", 0.0, graph(("/learner", L1)))[0] == []
    s2 = LearnerSource("/fleet/learner")
    assert s2.offer(L1, "a", 0.0, graph(("/fleet/learner", L1)))[0] == ["a"]


def test_no_learner_name_takes_every_publisher():
    s = LearnerSource("")
    assert s.offer(FOREIGN, "x", 0.0, lambda: pytest.fail("graph queried"))[0] == ["x"]


@pytest.mark.parametrize("bad", ["learner", "/", "/a//b", "/1x", "/a b", 5])
def test_a_learner_name_that_is_no_fully_qualified_node_name_is_refused(bad):
    with pytest.raises(ValueError, match="learner = .* allowed: the fully qualified name"):
        check_learner_name(bad)


def test_gids_as_rclpy_gives_them():
    assert gid_bytes({"implementation_identifier": "rmw_fastrtps_cpp", "data": b"\x01\x02"}) == b"\x01\x02"
    assert gid_bytes([1, 2]) == b"\x01\x02" and gid_bytes(None) == b""


def test_two_runs_on_one_domain_each_follow_their_own_learner():
    """Two runs share a domain: both learners are named /learner. A controller drops the other
    run's messages before judging (``ours``), so that learner's claim does not hold its own."""
    from mcem_ros.control.source import LearnerSource
    graph = lambda: [("/learner", b"A"), ("/learner", b"B")]  # noqa: E731
    src = LearnerSource("/learner", "policy", ours=lambda m: m[0] == "run-a")
    assert src.offer(b"B", ("run-b", 1), 0.0, graph) == ([], [])  # the other run's: dropped
    taken, _ = src.offer(b"A", ("run-a", 2), 0.0, graph)
    assert taken == [("run-a", 2)] and src.pinned == b"A"
    # a third endpoint of the same name that sends this run's messages (a copied run id) is held
    impostor = LearnerSource("/learner", "policy", ours=lambda m: m[0] == "run-a")
    assert impostor.offer(b"A", ("run-a", 1), 0.0, graph)[0] == [("run-a", 1)]
    assert impostor.offer(b"B", ("run-a", 9), 0.0, graph)[0] == []  # held: the pinned A is on the graph
    fresh = LearnerSource("/learner", "policy", ours=lambda m: m[0] == "run-a")
    fresh.senders.add(b"A")  # A sent this run's messages, not yet pinned
    assert fresh.offer(b"B", ("run-a", 9), 0.0, graph)[0] == []  # ambiguous: held

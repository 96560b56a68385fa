"""What a graph is made of: nodes, per-run overlay, recorded topics (run and launch file)."""

import pytest
import yaml

from uw_manipulator import graphspec, names


def test_nodes_in_start_order():
    assert graphspec.graph_nodes("smc", record=False) == [
        ("trajectory", "trajectory"), ("smc_controller", "smc_controller"), ("plant", "plant")]
    assert graphspec.graph_nodes("ctpd", record=True)[0] == ("recorder", "recorder")
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        graphspec.graph_nodes("pid", record=False)


def test_overlay_is_keyed_by_node_and_holds_the_run_settings(tmp_path):
    ov = graphspec.overlay("fsmc", mode="realtime", duration=2.5, bag=tmp_path / "b")
    plant = ov["plant"]
    assert plant["mode"] == "realtime" and plant["duration"] == 2.5
    assert plant["startup_subscribers"] == 2
    assert plant["wait_for"] == ["trajectory/ready", "fsmc_controller/ready", "recorder/ready"]
    # Reference and command reach the recorder as well before the nodes report ready.
    assert ov["trajectory"] == ov["fsmc_controller"] == {"ready_subscribers": 2}
    rec = ov["recorder"]
    assert rec["bag"] == str(tmp_path / "b")
    assert "/fsmc_controller/internals=std_msgs/msg/Float64MultiArray" in rec[
        "subscribe_at_start"]
    assert "/plant/finished=std_msgs/msg/Bool" in rec["subscribe_at_start"]
    text = yaml.safe_load(graphspec.overlay_yaml(ov))
    assert text["/**/plant"]["ros__parameters"] == plant


def test_a_larger_subscriber_count_asked_for_is_kept():
    assert graphspec.overlay("smc", plant={"startup_subscribers": 3})["plant"][
        "startup_subscribers"] == 3
    assert graphspec.overlay("smc", bag="b", plant={"startup_subscribers": 1})["plant"][
        "startup_subscribers"] == 2


def test_larger_counts_in_the_parameter_files_are_kept(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("/**/plant:\n  ros__parameters:\n    startup_subscribers: 4\n"
                 "/**/trajectory:\n  ros__parameters:\n    ready_subscribers: 3\n")
    ov = graphspec.overlay("fsmc", bag="b", params=[f])
    assert ov["plant"]["startup_subscribers"] == 4
    assert ov["trajectory"]["ready_subscribers"] == 3
    assert ov["fsmc_controller"]["ready_subscribers"] == 2
    assert graphspec.overlay("fsmc", params=[tmp_path / "missing.yaml"])["plant"][
        "startup_subscribers"] == 1


def test_without_a_bag_no_recorder_and_one_subscriber():
    ov = graphspec.overlay("smc")
    assert set(ov) == {"plant"} and ov["plant"]["startup_subscribers"] == 1
    assert "duration" not in ov["plant"] and "mode" not in ov["plant"]


def test_recorded_topics_follow_a_namespace_but_clock_stays_global():
    topics = dict(names.graph_topics("fsmc", "/arm1"))
    assert topics["/clock"] == "rosgraph_msgs/msg/Clock"
    assert topics["/arm1/joint_states"] == "sensor_msgs/msg/JointState"
    assert "/arm1/effort_controller/commands" in topics
    assert "/arm1/fsmc_controller/internals" in topics
    assert names.plant_finished("/arm1") == "/arm1/plant/finished"


def test_a_stats_reader_asked_for_is_waited_for_and_none_by_default():
    assert "stats_subscribers" not in graphspec.overlay("smc")["plant"]
    assert graphspec.overlay("smc", stats_readers=1)["plant"]["stats_subscribers"] == 1
    # The recorder subscribes to ~/stats as well: it must not stand in for the monitor.
    assert graphspec.overlay("smc", bag="b", stats_readers=1)["plant"]["stats_subscribers"] == 2
    assert graphspec.overlay("smc", stats_readers=1, plant={"stats_subscribers": 3})["plant"][
        "stats_subscribers"] == 3

"""uw_manipulator.nodes._common: what the node base reads of its arguments and reports of its
teardown (the nodes themselves are tested as processes in test_graph and test_wire)."""

from uw_manipulator.nodes._common import ros_parameter_arguments, slow_teardown


def test_ros_parameter_arguments_finds_files_and_the_names_meant_for_the_node():
    argv = ["plant", "--ros-args", "--params-file", "a.yaml", "-p", "dt:=0.1", "-p",
            "trajectory:lookahead:=2", "--param", "plant:rho:=1e3", "-r", "__ns:=/arm1", "--",
            "-p", "not_ros:=1", "--ros-args", "--params-file", "b.yaml"]
    assert ros_parameter_arguments(argv, "/plant") == (["a.yaml", "b.yaml"], ["dt", "rho"])
    # `-p node:name:=v` applies as rcl applies a section key: `plant` only at the root.
    argv = ["--ros-args", "-p", "plant:rho:=1.0", "-p", "/arm1/plant:cd:=1.0", "-p",
            "/**/plant:cm:=1.0", "-p", "m1:=2.0"]
    assert ros_parameter_arguments(argv, "/arm1/plant") == ([], ["cd", "cm", "m1"])


def test_a_slow_teardown_says_where_its_time_went():
    phases = [("predecessors", 10.0), ("clean-up", 10.1), ("acknowledgements", 10.15),
              ("", 13.75)]
    assert slow_teardown("plant", phases) == ("[plant] teardown took 3.75 s: predecessors "
                                              "0.10 s, clean-up 0.05 s, acknowledgements 3.60 s")
    assert slow_teardown("plant", phases[:3] + [("", 10.9)]) is None
    steps = [("the services", 0.0), ("the node", 0.01), ("rclpy's shutdown", 2.21), ("", 2.25)]
    assert slow_teardown("plant", steps, stage="destroying") == (
        "[plant] destroying took 2.25 s: the services 0.01 s, the node 2.20 s, rclpy's "
        "shutdown 0.04 s")


def test_parameters_fixed_at_start_are_read_only():
    """The descriptors say which parameters may change while the node runs, and rclpy holds
    to them: ``plant``'s disturbance, declared empty and then given its value, too."""
    import rclpy
    from graphutil import next_domain
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from uw_manipulator.nodes._common import SchemaNode

    ctx = Context()
    rclpy.init(context=ctx, domain_id=next_domain())
    try:
        node = SchemaNode("plant", context=ctx, start_parameter_services=False)
        try:
            for name in ("dt", "disturbance", "mode"):
                d = node.describe_parameter(name)
                assert d.read_only and "restart" in d.description, (name, d)
            assert node.get_parameter("disturbance").value == []
            runtime = [n for n, p in node._schema.items() if p.runtime]
            assert runtime, "the plant has parameters that may change at runtime"
            for name in runtime:
                assert not node.describe_parameter(name).read_only, name
            r = node.set_parameters([Parameter("dt", value=1e-4)])[0]
            assert not r.successful and "read-only" in r.reason, r.reason
            assert node.get_parameter("dt").value == 1e-3
            # The node's own check behind rclpy's, for a parameter declared otherwise.
            r = node._on_set_parameters([Parameter("dt", value=1e-4)])
            assert not r.successful and "restart" in r.reason, r.reason
            name = runtime[0]
            r = node.set_parameters([Parameter(name, value=node.get_parameter(name).value)])[0]
            assert r.successful, r.reason
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)

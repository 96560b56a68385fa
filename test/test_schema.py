"""Parameter files as rcl reads them: which sections apply to a node, in which order."""

import pytest

from conftest import REPO
from uw_manipulator import schema

PAPER = str(REPO / "config" / "paper.yaml")


@pytest.mark.parametrize("key,fqn,applies", [
    ("/**", "/plant", True), ("/**", "/arm1/plant", True),
    ("plant", "/plant", True), ("/plant", "/plant", True), ("plant", "/arm1/plant", False),
    ("/**/plant", "/plant", True), ("/**/plant", "/arm1/plant", True),
    ("/**/plant", "/arm1/sub/plant", True), ("/**/plant", "/plantx", False),
    ("/*/plant", "/arm1/plant", True), ("/*/plant", "/plant", False),
    ("/arm1/plant", "/arm1/plant", True), ("/arm1/plant", "/arm2/plant", False),
    ("/**/trajectory", "/plant", False),
])
def test_section_keys_match_like_rcl(key, fqn, applies):
    assert schema._matches(key, fqn) is applies


def test_later_sections_win_in_file_order(tmp_path):
    """rcl applies the sections file by file: a '/**' of a later file beats the node's own
    section of an earlier one."""
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("/**:\n  ros__parameters:\n    dt: 0.001\n"
                 "plant:\n  ros__parameters:\n    dt: 0.0005\n")
    b.write_text("/**:\n  ros__parameters:\n    dt: 0.0001\n")
    assert schema.node_params(schema.load_yaml([a, b]), "plant")["dt"] == 1e-4
    assert schema.node_params(schema.load_yaml([b, a]), "plant")["dt"] == 5e-4


def test_the_shipped_files_serve_a_namespaced_graph():
    files = schema.load_yaml([PAPER])
    for ns in ("/", "/arm1"):
        assert schema.node_params(files, "plant", namespace=ns)["duration"] == 10.0
        fsmc = schema.node_params(files, "fsmc_controller", namespace=ns)
        assert fsmc["epsilon"] == [1000.0, 750.0]


def test_ros_parameter_arguments_finds_files_and_the_names_meant_for_the_node():
    from uw_manipulator.nodes._common import ros_parameter_arguments

    argv = ["plant", "--ros-args", "--params-file", "a.yaml", "-p", "dt:=0.1", "-p",
            "trajectory:lookahead:=2", "--param", "plant:rho:=1e3", "-r", "__ns:=/arm1", "--",
            "-p", "not_ros:=1", "--ros-args", "--params-file", "b.yaml"]
    assert ros_parameter_arguments(argv, "plant") == (["a.yaml", "b.yaml"], ["dt", "rho"])


def test_rclpys_own_parameters_in_a_nodes_section_are_accepted():
    """A reloaded `ros2 param dump` holds rclpy's own parameters in the node's section."""
    files = schema.ParamFiles([("/plant", {"duration": 0.0, "use_sim_time": False,
                                           "start_type_description_service": True,
                                           "qos_overrides./clock.publisher.depth": 10})])
    assert schema.node_params(files, "plant")["duration"] == 0.0


def test_unknown_names_in_a_nodes_own_section_are_refused():
    files = schema.ParamFiles([("/**", {"use_sim_time": True, "gain": 1.0}),
                               ("/**/plant", {"mass1": 2.0})])
    with pytest.raises(schema.ParameterError, match="'mass1' is not a parameter of plant"):
        schema.node_params(files, "plant")
    assert schema.node_params(files, "trajectory")["dt"] == 1e-3


def test_node_help_lists_every_parameter_with_default_and_range():
    text = schema.node_help("plant")
    assert text.startswith("usage: ros2 run uw_manipulator plant")
    for p in schema.SCHEMAS["plant"]:
        assert f"  {p.name} " in text
    assert "default 0.001; allowed (0, 1] (s)" in text
    assert "runtime" in text          # max_command may change while the node runs


#: Plain scalars whose YAML 1.1 reading (PyYAML's) and rcl's differ, and some that agree.
SCALARS = ["1e3", "1.5e3", "1E-3", "+2e2", "-.5e-2", ".5", "1.", "5", "-0", "012", "08",
           "0x10", "0X1f", "0x1p3", "1_000", "0b11", "0o17", "1:30", "2026-12-21", "1e",
           "1e400", "99999999999999999999", ".inf", "-.Inf", "inf", "NaN", "y", "N", "yes",
           "Off", "TRUE", "tRUE", "yEs", "abc", "'1e3'"]


def test_parameter_files_are_typed_as_rcl_types_them(tmp_path):
    """``simulate``/``sweep``/``tune`` read a parameter file as the nodes do: every scalar of
    :data:`SCALARS` gets rcl's type and value (rcl parses the same file through rclpy here).
    With PyYAML's YAML 1.1 typing, ``rho: 1e3`` was the string '1e3', which the command line
    refused while a node took 1000.0."""
    import math

    import rclpy
    from rclpy.node import Node

    path = tmp_path / "scalars.yaml"
    path.write_text("probe:\n  ros__parameters:\n"
                    + "".join(f"    p{i}: {text}\n" for i, text in enumerate(SCALARS))
                    + "    n: 3\n    'on': [1e3, 2.5]\n")
    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        node = Node("probe", context=context, allow_undeclared_parameters=True,
                    automatically_declare_parameters_from_overrides=True)
        names = [f"p{i}" for i in range(len(SCALARS))] + ["n", "on"]
        rcl = {name: node.get_parameter(name).value for name in names}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    ours = schema.load_yaml([path]).get("probe")
    assert sorted(ours) == sorted(rcl)
    for name, value in rcl.items():
        mine = ours[name]
        assert type(mine) is type(value) or (isinstance(value, list) and mine == value), \
            (name, SCALARS[int(name[1:])] if name[1:].isdigit() else name, mine, value)
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(mine), name
        else:
            assert mine == value, (name, mine, value)


def test_a_number_in_exponent_form_is_a_number_and_a_quoted_one_names_the_type(tmp_path):
    path = tmp_path / "rho.yaml"
    path.write_text("plant:\n  ros__parameters:\n    rho: 1e3\n    m1: 2.5E0\n")
    values = schema.node_params(schema.load_yaml([path]), "plant")
    assert values["rho"] == 1000.0 and values["m1"] == 2.5
    path.write_text("plant:\n  ros__parameters:\n    rho: '1e3'\n")
    with pytest.raises(schema.ParameterError,
                       match=r"parameter 'rho' = '1e3' is not allowed: expected a double, \[0, "):
        schema.node_params(schema.load_yaml([path]), "plant")

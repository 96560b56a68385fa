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
    assert schema.applies_to(key, fqn) is applies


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


def test_a_number_in_exponent_form_is_a_number_and_a_quoted_one_names_the_type(tmp_path):
    path = tmp_path / "rho.yaml"
    path.write_text("plant:\n  ros__parameters:\n    rho: 1e3\n    m1: 2.5E0\n")
    values = schema.node_params(schema.load_yaml([path]), "plant")
    assert values["rho"] == 1000.0 and values["m1"] == 2.5
    path.write_text("plant:\n  ros__parameters:\n    rho: '1e3'\n")
    with pytest.raises(schema.ParameterError,
                       match=r"parameter 'rho' = '1e3' is not allowed: expected a double, \[0, "):
        schema.node_params(schema.load_yaml([path]), "plant")


def test_nested_namespace_sections_apply_as_rcl_applies_them(tmp_path):
    """rcl's nested form ``arm1: {plant: {ros__parameters: ...}}`` is the section arm1/plant."""
    from graphutil import rcl_parameters

    path = tmp_path / "nested.yaml"
    path.write_text("arm1:\n  plant:\n    ros__parameters:\n      dt: 0.002\n"
                    "  trajectory:\n    ros__parameters:\n      dt: 0.003\n"
                    "/**:\n  ros__parameters:\n    rho: 999.0\n")
    files = schema.load_yaml([path])
    for ns in ("/arm1", "/"):
        rcl = rcl_parameters(path, "plant", ["dt", "rho"], namespace=ns)
        ours = schema.node_params(files, "plant", namespace=ns)
        assert {k: ours[k] for k in rcl} == rcl, (ns, rcl)
        assert ("dt" in rcl) is (ns == "/arm1")

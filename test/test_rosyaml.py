"""uw_manipulator.rosyaml: parameter YAML read and written as rcl reads it."""

import math

from graphutil import rcl_parameters
from uw_manipulator import rosyaml, schema

#: Plain scalars whose YAML 1.1 reading (PyYAML's) and rcl's differ, and some that agree.
SCALARS = ["1e3", "1.5e3", "1E-3", "+2e2", "-.5e-2", ".5", "1.", "5", "-0", "012", "08",
           "0x10", "0X1f", "0x1p3", "1_000", "0b11", "0o17", "1:30", "2026-12-21", "1e",
           "1e400", "99999999999999999999", ".inf", "-.Inf", "inf", "NaN", "y", "N", "yes",
           "Off", "TRUE", "tRUE", "yEs", "abc", "'1e3'", "~", "null", ".nAn", "-.nan", ".NAN",
           "4.9e-324", "1e-310", "-.INF", ".iNf", "Infinity"]


def test_parameter_files_are_typed_as_rcl_types_them(tmp_path):
    """``simulate``/``sweep``/``tune`` read a parameter file as the nodes do: every scalar of
    :data:`SCALARS` gets rcl's type and value (rcl parses the same file through rclpy here).
    With PyYAML's YAML 1.1 typing, ``rho: 1e3`` was the string '1e3', which the command line
    refused while a node took 1000.0."""
    path = tmp_path / "scalars.yaml"
    path.write_text("probe:\n  ros__parameters:\n"
                    + "".join(f"    p{i}: {text}\n" for i, text in enumerate(SCALARS))
                    + "    n: 3\n    'on': [1e3, 2.5]\n")
    names = [f"p{i}" for i in range(len(SCALARS))] + ["n", "on"]
    rcl = rcl_parameters(path, "probe", names)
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



def test_strings_are_written_so_that_rcl_reads_them_back_as_strings(tmp_path):
    """An overlay or a sweep's params file holding a string such as a bag path '1e3', 'y' or
    '08': written plain, rcl (and our loader) would read a double or a bool."""
    strings = ["1e3", "y", "on", "08", "0x10", ".inf", "true", "5", "", "<<", "~", "null",
               "plain/path", "with: colon", "1_000", "2026-12-21"]
    doc = {"probe": {"ros__parameters": {f"s{i}": v for i, v in enumerate(strings)}}}
    path = tmp_path / "strings.yaml"
    path.write_text(rosyaml.dump(doc))
    assert rosyaml.load(path.read_text()) == doc
    got = rcl_parameters(path, "probe", [f"s{i}" for i in range(len(strings)) if strings[i]])
    assert got == {f"s{i}": v for i, v in enumerate(strings) if v}, got

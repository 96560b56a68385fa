"""uw_manipulator.names: the one home of executables, controllers and topics."""

import ast
import runpy
from pathlib import Path

from conftest import REPO
from uw_manipulator import names


def test_names_import_nothing_but_the_standard_library():
    tree = ast.parse((REPO / "uw_manipulator" / "names.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"__future__"}


def test_setup_installs_exactly_the_executables_named_here():
    ns = runpy.run_path(str(REPO / "uw_manipulator" / "names.py"))
    assert tuple(ns["EXECUTABLES"]) == names.EXECUTABLES
    scripts = {p.name for p in (REPO / "scripts").iterdir()}
    assert scripts == set(names.EXECUTABLES)
    assert set(names.ROLES) == set(names.EXECUTABLES)


def test_every_controller_has_an_executable_and_a_node_module():
    for kind, node in names.CONTROLLERS.items():
        assert node in names.EXECUTABLES
        assert (REPO / "uw_manipulator" / "nodes" / f"{node}.py").exists()


def test_resolve():
    assert names.resolve("joint_states") == "/joint_states"
    assert names.resolve("joint_states", "/arm1/") == "/arm1/joint_states"
    assert names.resolve("/clock", "/arm1") == "/clock"
    assert names.resolve("~/stats", "/", "plant") == "/plant/stats"


def test_beside_names_a_private_topic_of_the_same_node():
    assert names.beside("/arm1/recorder/ready", names.RECORDED) == "/arm1/recorder/recorded"
    assert names.beside("/recorder/ready/", names.RECORDED) == "/recorder/recorded"


def test_no_other_module_spells_the_contract_topics():
    """The topic names live in names.py; the package's other modules read them from there."""
    spelled = []
    for path in (REPO / "uw_manipulator").rglob("*.py"):
        if path.name == "names.py":
            continue
        text = path.read_text()
        for literal in ('"/joint_states"', '"/reference_trajectory"',
                        '"/effort_controller/commands"', '"joint_states"'):
            if literal in text:
                spelled.append(f"{Path(path).relative_to(REPO)}: {literal}")
    assert not spelled, spelled

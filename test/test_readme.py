"""The README stays current: commands, parameters, executables, CI."""

import re

from uw_manipulator import config
from uw_manipulator.cli import EXECUTABLES
from conftest import REPO

README = (REPO / "README.md").read_text()


def test_readme_opens_with_the_two_commands():
    block = re.search(r"```bash\n(.*?)```", README, re.S).group(1).strip().splitlines()
    assert len(block) == 2
    assert "uw-manipulator paper" in block[0] and "pytest" in block[1]
    ci = (REPO / ".ci" / "run").read_text()
    assert block[1] in ci, "CI must run the README's test command"


def test_every_parameter_and_executable_is_documented():
    for node, params in config.SCHEMAS.items():
        assert f"`{node}`" in README
        for p in params:
            if not p.name.startswith("nominal."):
                assert f"`{p.name}`" in README, (node, p.name)
    for exe in EXECUTABLES:
        assert exe in README

"""YAML as rcl's parameter-file parser types it: one loader (and its dumper) for every file the
command line reads or writes that a node reads too.

Standard library and yaml only (the launcher and the launch file write overlays with it).
"""

from __future__ import annotations

import math
import re
import sys

import yaml

_RCL_TRUE = frozenset("y Y yes Yes YES true True TRUE on On ON".split())
_RCL_FALSE = frozenset("n N no No NO false False FALSE off Off OFF".split())
_RCL_INT = re.compile(r"[-+]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)\Z")
_RCL_FLOAT = re.compile(r"[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:e[-+]?[0-9]+)?"
                        r"|inf(?:inity)?|nan"
                        r"|0x(?:[0-9a-f]+\.?[0-9a-f]*|\.[0-9a-f]+)(?:p[-+]?[0-9]+)?)\Z",
                        re.IGNORECASE)
#: YAML's spellings, which rcl takes in exactly these cases (a signed NaN is a string to it).
_RCL_YAML_FLOAT = {f"{sign}.{word}": float(f"{sign}{word}") for sign in ("", "-", "+")
                   for word in ("inf", "Inf", "INF")}
_RCL_YAML_FLOAT.update({".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan})


def _rcl_int(text: str) -> int | None:
    """``text`` as ``strtol(text, &end, 0)`` reads all of it (a 64-bit ``long``), else None."""
    if not _RCL_INT.match(text):
        return None
    digits = text.lstrip("+-")
    base = 16 if digits[:2] in ("0x", "0X") else 8 if len(digits) > 1 and digits[0] == "0" else 10
    value = int(digits[2:] if base == 16 else digits, base) * (-1 if text[0] == "-" else 1)
    return value if -2**63 <= value < 2**63 else None      # ERANGE: rcl tries a double


def _rcl_float(text: str) -> float | None:
    """``text`` as rcl reads a double: YAML's ``.inf``/``.nan`` spellings, or what ``strtod``
    reads whole without a range error (overflow, underflow, subnormal), else None."""
    if text in _RCL_YAML_FLOAT:
        return _RCL_YAML_FLOAT[text]
    if not _RCL_FLOAT.match(text):
        return None
    body = text.lstrip("+-").lower()
    if body.startswith("0x"):
        value, mantissa = float.fromhex(text), body[2:].split("p")[0]
    else:
        value, mantissa = float(text), body.split("e")[0]
    if body[:3] not in ("inf", "nan") and (
            math.isinf(value) or 0.0 < abs(value) < sys.float_info.min
            or (value == 0.0 and mantissa.strip("0.") != "")):
        return None                      # ERANGE: a string to rcl
    return value


class RosYamlLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):   # libyaml parses
    """YAML whose plain scalars are typed as rcl's parameter-file parser types them, so that
    ``simulate``, ``sweep`` and ``tune`` read a file as the nodes do.

    PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent: ``1e3`` and
    ``1.5e3`` were strings here (and refused) while a node read them as 1000.0 and 1500.0.
    rcl (probed through rclpy) takes ``y``/``yes``/``true``/``on`` in three spellings and their
    opposites as booleans; then a scalar that ``strtol`` (base 0: decimal, ``0x`` hex,
    leading-``0`` octal) reads whole as an integer; then one ``strtod`` reads whole (``1e3``,
    ``08``, ``inf``, ``0x1p3``) as a double; anything else (``1_000``, ``0b11``, ``1:30``,
    ``2026-12-21``, ``1e400``, ``~``, ``null``, ``-.nan``) as a string.  An empty value is
    YAML's null; quoted scalars and merge keys are YAML's; mapping keys are their text (``n:``
    and ``on:`` name parameters, as in rcl).
    """

    def construct_mapping(self, node, deep=False):
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                key.tag = "tag:yaml.org,2002:str"
        return super().construct_mapping(node, deep)

    def resolve(self, kind, value, implicit):
        if kind is yaml.ScalarNode and implicit[0] and value not in ("", "<<"):
            return plain_tag(value)
        return super().resolve(kind, value, implicit)


def plain_tag(value: str) -> str:
    """The YAML tag rcl gives the plain (unquoted) scalar ``value``."""
    if value in _RCL_TRUE or value in _RCL_FALSE:
        return "tag:yaml.org,2002:bool"
    if _rcl_int(value) is not None:
        return "tag:yaml.org,2002:int"
    if _rcl_float(value) is not None:
        return "tag:yaml.org,2002:float"
    return "tag:yaml.org,2002:str"


RosYamlLoader.add_constructor("tag:yaml.org,2002:bool",
                              lambda loader, node: loader.construct_scalar(node) in _RCL_TRUE)
RosYamlLoader.add_constructor("tag:yaml.org,2002:int",
                              lambda loader, node: _rcl_int(loader.construct_scalar(node)))
RosYamlLoader.add_constructor("tag:yaml.org,2002:float",
                              lambda loader, node: _rcl_float(loader.construct_scalar(node)))


def error_line(exc: Exception) -> str:
    """A YAML error (or a file that is not text) as the one line our errors print."""
    return f"not valid YAML ({' '.join(str(exc).split())})"


def load(stream):
    """``yaml.safe_load`` with scalars typed as in a ROS parameter file (:class:`RosYamlLoader`)."""
    return yaml.load(stream, Loader=RosYamlLoader)   # noqa: S506 - a SafeLoader subclass


class RosYamlDumper(yaml.SafeDumper):
    """``yaml.safe_dump`` whose strings come back as strings through :class:`RosYamlLoader`
    (and rcl): a plain ``y``, ``08`` or ``1e3`` would be read as a bool or a double, so such a
    string is quoted."""


def _represent_str(dumper, value: str):
    quote = value in ("", "<<") or plain_tag(value) != "tag:yaml.org,2002:str"
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style="'" if quote else None)


RosYamlDumper.add_representer(str, _represent_str)


def dump(doc, **kw) -> str:
    """``doc`` as YAML text that :func:`load` (and rcl) read back the same."""
    return yaml.dump(doc, Dumper=RosYamlDumper, **kw)

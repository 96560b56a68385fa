"""Study specs (INTERFACES.md, Studies): read, validate against the parameter schema, describe.

Every check runs before anything is simulated, and every error is a :class:`SpecError` whose
message is one line starting with the key at fault (``vary.plant.cd: ...``).  Values are
validated with the very :class:`~uw_manipulator.schema.Param` entries the nodes declare, so a
spec allows exactly what a params file allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from uw_manipulator import rosyaml, schema
from uw_manipulator.metrics import METRIC_LABELS
from uw_manipulator.names import CONTROLLERS, PLANT, TRAJECTORY
from uw_manipulator.paths import config_file

#: Per-joint metrics of :func:`uw_manipulator.metrics.summarize` (objective keys, columns).
METRICS = tuple(METRIC_LABELS)
#: |θ̇| (rad/s) above which a run counts as diverged (the paper's runs stay below 75 rad/s).
MAX_RATE = 1e3
#: Report's tracking tolerance on the settled RMS error of each joint, rad.
TOLERANCE = 0.05

#: Parameters that mean nothing offline or belong to the spec itself.
NOT_VARIED = {"dt": "the control period is shared by every node: set it in a base file",
              "duration": "the spec's duration sets it"}
OFFLINE_UNUSED = {"mode", "command_timeout", "startup_timeout", "startup_subscribers",
                  "stats_subscribers", "max_recorder_lag", "wait_for", "max_command",
                  "on_bad_command", "publish_breakdown", "publish_markers", "marker_period",
                  "stats_period", "lookahead"}
DISTRIBUTIONS = ("grid", "uniform", "normal", "relative")
SEARCHES = ("uniform", "log_uniform")

SWEEP_KEYS = {"base", "controllers", "duration", "samples", "seed", "vary", "tolerance",
              "max_rate"}
TUNE_KEYS = {"base", "controller", "duration", "seed", "vary", "search", "objective",
             "robust_over", "trials", "max_rate", "tolerance"}


class SpecError(ValueError):
    """A spec that cannot run; the message is one line naming the key."""


@dataclass(frozen=True)
class Vary:
    """One ``vary`` entry: a node parameter and how its values are chosen.

    ``args`` holds the grid's checked values, or the distribution's two arrays (uniform: low and
    high bounds; normal: mean and standard deviation; relative: turned into uniform bounds).
    """

    key: str
    node: str
    param: schema.Param
    kind: str
    args: tuple

    @property
    def random(self) -> bool:
        return self.kind != "grid"

    @property
    def scalar(self) -> bool:
        return self.param.kind in ("int", "double", "bool", "string")

    def draw(self, rng: np.random.Generator):
        """One random value (float, or list of float for arrays)."""
        a, b = self.args
        v = rng.normal(a, b) if self.kind == "normal" else rng.uniform(a, b)
        return float(v) if self.scalar else np.asarray(v, dtype=float).reshape(-1).tolist()


@dataclass(frozen=True)
class Search:
    """One ``search`` entry of ``tune``: element-wise ranges of a controller parameter."""

    key: str
    node: str
    param: schema.Param
    log: bool
    low: tuple
    high: tuple

    def names(self) -> list[str]:
        """Optuna parameter names, one per element (``key`` or ``key[i]``)."""
        if self.param.kind == "double":
            return [self.key]
        return [f"{self.key}[{i}]" for i in range(len(self.low))]


@dataclass
class Spec:
    """A validated sweep or tune spec."""

    kind: str
    path: Path
    text: str
    base: list[str]
    files: dict
    controllers: tuple
    duration: float
    seed: int
    samples: int
    vary: list[Vary]
    tolerance: float = TOLERANCE
    max_rate: float = MAX_RATE
    search: list[Search] = field(default_factory=list)
    objective: dict = field(default_factory=dict)
    robust_samples: int = 0
    robust_quantile: float | None = None
    trials: int = 0

    def base_values(self, node: str) -> dict:
        """Validated parameters of ``node`` from the base files alone."""
        return schema.node_params(self.files, node)


def _fail(key: str, text: str):
    raise SpecError(f"{key}: {text}")


def _number(key, v, lo=None, integer=False, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(key, f"must be a {'whole ' if integer else ''}number (got {v!r})")
    if integer and not float(v).is_integer():
        _fail(key, f"must be a whole number (got {v!r})")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        _fail(key, f"must be {'>' if lo_open else '>='} {lo:g} (got {v!r})")
    return int(v) if integer else float(v)


def _check(key, param: schema.Param, value):
    try:
        return param.check(value)
    except schema.ParameterError as exc:
        _fail(key, str(exc))


def _target(key: str, prefix: str, nodes) -> tuple[str, schema.Param]:
    """``<node>.<parameter>`` → (node, Param), refusing what cannot be varied offline."""
    node, _, name = key.partition(".")
    full = f"{prefix}.{key}"
    if node not in nodes:
        _fail(full, f"unknown node {node!r}; expected one of {', '.join(nodes)}")
    spec = schema.schema(node)
    if name not in spec:
        _fail(full, f"{node} has no parameter {name!r}")
    if name in NOT_VARIED:
        _fail(full, NOT_VARIED[name])
    if name in OFFLINE_UNUSED:
        _fail(full, "not used by the offline closed loop")
    return node, spec[name]


def _bounds(key, param, pair, what):
    """Two values of the parameter's shape (the distribution's arguments)."""
    if not isinstance(pair, (list, tuple)) or len(pair) != 2:
        _fail(key, f"{what} needs two entries [{'low, high' if what != 'normal' else 'mean, sd'}]"
                   f" (got {pair!r})")
    if param.kind not in ("double", "double_array"):
        _fail(key, f"{what} needs a real-valued parameter ({param.name} is a {param.kind}: "
                   "use a grid)")
    a, b = pair
    if param.kind == "double_array" and not (isinstance(a, list) and isinstance(b, list)
                                             and len(a) == len(b)):
        _fail(key, f"{param.name} is an array: {what} takes two lists of equal length, "
                   f"element-wise (got {pair!r})")
    return a, b


def _vary_entry(name, node, param, body, base) -> Vary:
    key = f"vary.{name}"
    if not isinstance(body, dict) or len(body) != 1 or next(iter(body)) not in DISTRIBUTIONS:
        _fail(key, f"needs exactly one of {', '.join(DISTRIBUTIONS)} (got {body!r})")
    kind, arg = next(iter(body.items()))
    if kind == "grid":
        if not isinstance(arg, list) or not arg:
            _fail(key, f"grid needs a non-empty list of values (got {arg!r})")
        return Vary(name, node, param, kind, tuple(_check(key, param, v) for v in arg))
    if kind == "relative":
        f = _number(key, arg, lo=0.0)
        if param.kind not in ("double", "double_array"):
            _fail(key, f"relative needs a real-valued parameter ({param.name} is a {param.kind})")
        b = np.asarray(base, dtype=float)
        lo, hi = np.minimum(b * (1 - f), b * (1 + f)), np.maximum(b * (1 - f), b * (1 + f))
        pair = (lo.tolist(), hi.tolist()) if param.kind == "double_array" else (float(lo),
                                                                                 float(hi))
        for v in pair:
            _check(key, param, v)
        return Vary(name, node, param, "uniform", pair)
    a, b = _bounds(key, param, arg, kind)
    if kind == "uniform":
        a, b = _check(key, param, a), _check(key, param, b)
        if np.any(np.asarray(a) > np.asarray(b)):
            _fail(key, f"uniform bounds must be [low, high] with low <= high (got {arg!r})")
    else:
        a = _check(key, param, a)
        sd = np.asarray(b, dtype=float)
        if not np.all(np.isfinite(sd)) or np.any(sd < 0):
            _fail(key, f"normal standard deviation must be >= 0 (got {b!r})")
        b = sd.tolist() if param.kind == "double_array" else float(sd)
    return Vary(name, node, param, kind, (a, b))


def _search_entry(name, node, param, body) -> Search:
    key = f"search.{name}"
    if not isinstance(body, dict) or len(body) != 1 or next(iter(body)) not in SEARCHES:
        _fail(key, f"needs exactly one of {', '.join(SEARCHES)} (got {body!r})")
    kind, arg = next(iter(body.items()))
    a, b = _bounds(key, param, arg, kind)
    a, b = _check(key, param, a), _check(key, param, b)
    lo, hi = np.atleast_1d(a).tolist(), np.atleast_1d(b).tolist()
    if any(x > y for x, y in zip(lo, hi)):
        _fail(key, f"{kind} bounds must be [low, high] with low <= high (got {arg!r})")
    if kind == "log_uniform" and min(lo) <= 0:
        _fail(key, f"log_uniform bounds must be > 0 (got {arg!r})")
    return Search(name, node, param, kind == "log_uniform", tuple(lo), tuple(hi))


def parse(text: str, path: Path, kind: str) -> Spec:
    """Validate a spec's YAML ``text`` for ``kind`` ('sweep' or 'tune')."""
    try:
        doc = rosyaml.load(text)     # numbers typed as in the base parameter files
    except yaml.YAMLError as exc:
        raise SpecError(f"spec: {rosyaml.error_line(exc)}") from None
    if not isinstance(doc, dict):
        raise SpecError("spec: top level must be a mapping of keys such as base, vary")
    allowed = SWEEP_KEYS if kind == "sweep" else TUNE_KEYS
    for key in doc:
        if key not in allowed:
            hint = {"controllers": " (tune takes one `controller`)",
                    "controller": " (a sweep takes a list `controllers`)",
                    "samples": " (tune: robust_over.samples)"}.get(key, "")
            _fail(str(key), f"not a {kind} spec key{hint}; known: {', '.join(sorted(allowed))}")

    base = doc.get("base", ["paper.yaml"])
    if isinstance(base, str):
        base = [base]
    if not isinstance(base, list) or not all(isinstance(b, str) for b in base):
        _fail("base", f"must be a list of params files (got {base!r})")
    # Bare names are presets (paper.yaml), other paths are relative to the spec.
    resolved = []
    for b in base:
        near = path.parent / b
        try:
            resolved.append(str(near if near.is_file() else config_file(b)))
        except FileNotFoundError as exc:
            _fail("base", str(exc))
    try:
        files = schema.load_yaml(resolved)
    except (schema.ParameterError, OSError, yaml.YAMLError) as exc:
        _fail("base", " ".join(str(exc).split()))

    if kind == "sweep":
        ctrls = doc.get("controllers", ["fsmc"])
        if not isinstance(ctrls, list) or not ctrls:
            _fail("controllers", f"must be a non-empty list (got {ctrls!r})")
    else:
        ctrls = [doc.get("controller", "fsmc")]
    ckey = "controllers" if kind == "sweep" else "controller"
    for c in ctrls:
        if c not in CONTROLLERS:
            _fail(ckey, f"unknown controller {c!r}; expected one of {', '.join(CONTROLLERS)}")
    if len(set(ctrls)) != len(ctrls):
        _fail(ckey, f"lists a controller twice ({ctrls!r})")
    nodes = (PLANT, TRAJECTORY, *(CONTROLLERS[c] for c in ctrls))
    for node in nodes:
        try:
            values = schema.node_params(files, node)
        except schema.ParameterError as exc:
            _fail("base", str(exc))
        if node != PLANT and values["dt"] != schema.node_params(files, PLANT)["dt"]:
            _fail("base", f"{node} dt {values['dt']} differs from the plant's")

    duration = _number("duration", doc.get("duration", 10.0), lo=0.0, lo_open=True)
    samples = _number("samples", doc.get("samples", 1), lo=0, integer=True)
    seed = _number("seed", doc.get("seed", 0), lo=0, integer=True)
    tolerance = _number("tolerance", doc.get("tolerance", TOLERANCE), lo=0.0, lo_open=True)
    max_rate = _number("max_rate", doc.get("max_rate", MAX_RATE), lo=0.0, lo_open=True)

    vary_doc = doc.get("vary") or {}
    if not isinstance(vary_doc, dict):
        _fail("vary", f"must map <node>.<parameter> to a distribution (got {vary_doc!r})")
    vary = []
    for key, body in vary_doc.items():
        node, param = _target(str(key), "vary", nodes)
        base_value = schema.node_params(files, node)[param.name]
        vary.append(_vary_entry(str(key), node, param, body, base_value))
    if any(v.random for v in vary) and samples < 1 and kind == "sweep":
        _fail("samples", "must be >= 1 when vary draws random values")

    spec = Spec(kind=kind, path=path, text=text, base=resolved, files=files,
                controllers=tuple(ctrls), duration=duration, seed=seed, samples=samples,
                vary=vary, tolerance=tolerance, max_rate=max_rate)
    if kind == "tune":
        _parse_tune(doc, spec)
    return spec


def _parse_tune(doc: dict, spec: Spec) -> None:
    node = CONTROLLERS[spec.controllers[0]]
    search_doc = doc.get("search")
    if not isinstance(search_doc, dict) or not search_doc:
        _fail("search", "needs at least one <controller node>.<parameter> with a range")
    for key, body in search_doc.items():
        target_node, param = _target(str(key), "search", (node,))
        if str(key) in {v.key for v in spec.vary}:
            _fail(f"search.{key}", "is also in vary: a parameter is either searched or varied")
        spec.search.append(_search_entry(str(key), target_node, param, body))
    objective = doc.get("objective", {"rms_error_settled": 1.0})
    if not isinstance(objective, dict) or not objective:
        _fail("objective", "must map summarize() metrics to weights")
    for name, w in objective.items():
        if name not in METRICS:
            _fail(f"objective.{name}", f"not a metric; expected one of {', '.join(METRICS)}")
        spec.objective[name] = _number(f"objective.{name}", w)
    robust = doc.get("robust_over")
    if robust is not None:
        if not isinstance(robust, dict) or not set(robust) <= {"samples", "quantile"}:
            _fail("robust_over", f"takes samples and optionally quantile (got {robust!r})")
        spec.robust_samples = _number("robust_over.samples", robust.get("samples", 8), lo=1,
                                      integer=True)
        if "quantile" in robust:
            q = _number("robust_over.quantile", robust["quantile"], lo=0.0)
            if q > 1:
                _fail("robust_over.quantile", f"must be in [0, 1] (got {q!r})")
            spec.robust_quantile = q
        if not spec.vary:
            _fail("robust_over", "needs a vary block to draw the model mismatch from")
    spec.samples = spec.robust_samples
    spec.trials = _number("trials", doc.get("trials", 50), lo=1, integer=True)


def load(path, kind: str) -> Spec:
    """Read and validate the spec file at ``path`` (or a spec shipped in ``config/studies/``,
    by its bare name, as ``--params`` finds presets)."""
    try:
        path = config_file(str(path), "config/studies", "spec")
    except FileNotFoundError as exc:
        raise SpecError(f"spec: {exc}") from None
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"spec: cannot read {path} ({exc.strerror})") from None
    return parse(text, path, kind)

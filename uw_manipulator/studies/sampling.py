"""Samples of a spec's ``vary`` block: which parameter values each run gets.

Grid entries multiply (every combination); random entries give ``samples`` draws, the same for
every grid point and every controller (a paired comparison).  Draw ``d`` comes from its own
generator seeded with ``(seed, d)``, so it does not depend on how many samples there are, on
which worker runs it, or on the order runs finish in.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from uw_manipulator import schema
from uw_manipulator.studies.spec import Spec, SpecError, Vary


@dataclass(frozen=True)
class Sample:
    """Sample ``index``: the value of every varied ``<node>.<parameter>`` key."""

    index: int
    values: dict

    def overrides(self) -> dict:
        """``{node: {parameter: value}}``, as :func:`uw_manipulator.schema.node_params` takes."""
        out: dict = {}
        for key, v in self.values.items():
            node, _, name = key.partition(".")
            out.setdefault(node, {})[name] = v
        return out


def draw(vary: list[Vary], seed: int, samples: int) -> list[Sample]:
    """Every sample, in index order (grid point major, draw minor)."""
    grids = [v for v in vary if not v.random]
    random = [v for v in vary if v.random]
    draws = samples if random else 1
    combos = list(itertools.product(*(v.args for v in grids)))
    out = []
    for g, combo in enumerate(combos):
        for d in range(draws):
            rng = np.random.default_rng([seed, d])
            values = {}
            for v in vary:      # spec order, so the columns follow the spec
                values[v.key] = (combo[grids.index(v)] if not v.random else v.draw(rng))
            out.append(Sample(g * draws + d, values))
    return out


def checked(spec: Spec, samples: list[Sample]) -> list[Sample]:
    """Refuse a draw outside its parameter's allowed range (normal tails) before anything
    runs, and check that every sample builds a valid plant."""
    from uw_manipulator import config

    for s in samples:
        for v in spec.vary:
            if v.random:
                try:
                    v.param.check(s.values[v.key])
                except schema.ParameterError as exc:
                    raise SpecError(f"vary.{v.key}: sample {s.index} drew a value that is not "
                                    f"allowed ({exc})") from None
        plant = s.overrides().get("plant")
        if plant:
            try:
                config.build_plant(schema.node_params(spec.files, "plant", plant))
            except ValueError as exc:
                raise SpecError(f"vary: sample {s.index} gives an invalid plant ({exc})") from None
    return samples


def columns(vary: list[Vary], samples: list[Sample]) -> list[tuple[str, str, int | None]]:
    """Table columns of the varied values: ``(column, key, element or None)``; arrays get one
    column per element (``plant.current[0]``), as many as the longest value has."""
    out = []
    for v in vary:
        if v.scalar:
            out.append((v.key, v.key, None))
            continue
        width = max((len(s.values[v.key]) for s in samples), default=0)
        out.extend((f"{v.key}[{i}]", v.key, i) for i in range(width))
    return out


def value_of(sample: Sample, key: str, element: int | None):
    """A sample's value in one column (NaN where an array is shorter)."""
    v = sample.values[key]
    if element is None:
        return v
    return v[element] if element < len(v) else float("nan")

"""The scheme registry and the declared capabilities of the Shielding interface."""

from __future__ import annotations

import pytest

from mbds_formal.envs.gridworld_abstraction import RIGHT, STAY, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.errors import FormatError, ShieldError
from mbds_formal.shields import schemes
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding, explore_closed_loop
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.interface import (
    EVERY,
    NONE,
    Capabilities,
    capabilities_of,
    missing_capability,
    supports,
)

GRID = parse_map("name tiny\ngrid\n....\n.#..\n....\n")
AB = GridworldAbstraction(GRID, 2)
START = AB.state_of_cells([(0, 0), (2, 3)])


def test_the_builtin_names_and_their_classes():
    assert schemes.names()[:3] == ("central", "factored", "dynamic")
    assert schemes.stored_names()[:3] == ("central", "factored", "dynamic")
    built = {n: schemes.make(n, AB, 2) for n in ("central", "factored", "dynamic")}
    assert isinstance(built["central"], CentralizedShielding)
    assert isinstance(built["factored"], FactoredShielding)
    assert isinstance(built["dynamic"], DynamicShielding)


def test_unknown_scheme_lists_the_known_ones():
    with pytest.raises(ShieldError, match="unknown shielding scheme 'magic': expected one of "):
        schemes.make("magic", AB, 2)
    with pytest.raises(ShieldError) as err:
        schemes.get("magic")
    for name in schemes.names():
        assert name in str(err.value)


def test_options_go_to_the_scheme_that_takes_them():
    dyn = schemes.make("dynamic", AB, 2, radius=5, duration=1)
    assert isinstance(dyn, DynamicShielding) and dyn.radius == 5 and dyn.duration == 1
    fac = schemes.make("factored", AB, 1, region_size=2, capacity=1)
    assert isinstance(fac, FactoredShielding) and (fac.region_size, fac.capacity) == (2, 1)
    assert schemes.make("dynamic", AB, 2, radius=None).radius == 4  # type: ignore[attr-defined]
    with pytest.raises(ShieldError, match="the central scheme takes no radius"):
        schemes.make("central", AB, 2, radius=3)
    with pytest.raises(ShieldError, match=r"takes no capacity \(its options: radius\)"):
        schemes.make("dynamic", AB, 2, capacity=3)
    with pytest.raises(ShieldError, match="clustering radius 1"):  # the scheme's own check
        schemes.make("dynamic", AB, 2, radius=1)


def test_register_refuses_a_taken_name():
    with pytest.raises(ShieldError, match="already registered"):
        schemes.register(schemes.Scheme("dynamic", DynamicShielding))


def test_from_file_rebuilds_the_stored_options():
    sf = schemes.synthesize(GRID, 2, 2, "dynamic", [(0, 0), (2, 3)], radius=3, duration=1)
    assert sf.config == {"radius": 3, "duration": 1}
    sh = schemes.from_file(sf)
    assert isinstance(sh, DynamicShielding) and (sh.radius, sh.duration) == (3, 1)
    # options a scheme does not take are not stored
    central = schemes.synthesize(GRID, 2, 1, "central", [(0, 0), (2, 3)], radius=3)
    assert central.config == {}
    sf.config = {"radius": "3"}
    with pytest.raises(FormatError, match=r"\$\.config\.radius: expected int, got str"):
        schemes.from_file(sf)
    sf.config = {}
    with pytest.raises(FormatError, match="missing field 'radius'"):
        schemes.from_file(sf)


@pytest.mark.parametrize("name", ["central", "factored", "dynamic"])
def test_builtin_schemes_declare_every_capability(name):
    sh = schemes.make(name, AB, 2)
    assert capabilities_of(sh) == EVERY
    for cap in ("snapshot", "safe_actions", "counters"):
        assert supports(sh, cap)
    sh.reset(START)
    snap = sh.snapshot()  # type: ignore[attr-defined]
    sh.step(START, (RIGHT, STAY))
    sh.restore(snap)  # type: ignore[attr-defined]
    assert sh.snapshot() == snap  # type: ignore[attr-defined]
    assert "interventions" in sh.counters()  # type: ignore[attr-defined]


class _Stay:
    """A scheme that declares nothing: every agent stays."""

    def reset(self, state):
        pass

    def step(self, state, proposed):
        return (STAY,) * len(proposed), tuple(p != STAY for p in proposed)


def test_an_undeclared_scheme_supports_nothing_and_is_checked_by_replay():
    sh = _Stay()
    assert capabilities_of(sh) == NONE
    assert not any(supports(sh, c) for c in ("snapshot", "safe_actions", "counters"))
    with pytest.raises(ShieldError, match="_Stay does not declare the capability 'snapshot'"):
        explore_closed_loop(sh, AB, [START])
    assert check_shielding(sh, AB, [START], 2) is None  # replays every prefix instead


def test_declarations_are_checked():
    class Lying(_Stay):
        capabilities = Capabilities(snapshot=True)

    with pytest.raises(ShieldError, match=r"declares the capability 'snapshot' but has no"):
        supports(Lying(), "snapshot")

    class Wrong(_Stay):
        capabilities = {"snapshot": True}

    with pytest.raises(ShieldError, match="not a mbds_formal.shields.interface.Capabilities"):
        supports(Wrong(), "snapshot")
    with pytest.raises(ShieldError, match="unknown shielding capability 'undo'"):
        supports(_Stay(), "undo")  # type: ignore[call-overload]
    err = missing_capability(_Stay(), "counters", "the benchmark")
    assert "counters()" in str(err) and "the benchmark" in str(err) and "none" in str(err)

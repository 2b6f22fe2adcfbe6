"""The package's public faces: the names a user starts from resolve, stay cheap to
import, and every sub-package's ``__all__`` names what it has."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import mbds_formal

PACKAGES = [
    "mbds_formal",
    "mbds_formal.ltl",
    "mbds_formal.automata",
    "mbds_formal.symbolic",
    "mbds_formal.games",
    "mbds_formal.envs",
    "mbds_formal.shields",
    "mbds_formal.marl",
]


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_exists(name):
    mod = importlib.import_module(name)
    assert mod.__all__, name
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, (name, missing)


def test_top_level_names_are_the_stage_objects():
    from mbds_formal.envs import gridworld_v0
    from mbds_formal.ltl.spec import load_spec
    from mbds_formal.shields.dynamic import DynamicShielding

    assert mbds_formal.load_spec is load_spec
    assert mbds_formal.DynamicShielding is DynamicShielding
    assert mbds_formal.gridworld_v0 is gridworld_v0
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mbds_formal.nope  # noqa: B018


def test_importing_the_package_loads_no_heavy_dependency():
    code = (
        "import sys, mbds_formal, mbds_formal.envs; "
        "print(sorted(m for m in ('dd', 'pettingzoo', 'numpy', 'mpe2') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_shields_exports_no_internals():
    import mbds_formal.shields as shields

    for internal in (
        "GroupShieldFactory",
        "ObligationWatch",
        "cluster_agents",
        "nearest",
        "ShieldGame",
    ):
        assert internal not in shields.__all__

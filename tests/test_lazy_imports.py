"""``import engine`` is cheap (issue 16 part 7): the package's public names load their modules
at first use (PEP 562), scipy.stats comes with the first test levels that need a root."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import engine

HEAVY = ("scipy.stats", "scipy.optimize", "sympy", "numba", "engine.gauss_helmert")


def _loaded_after(code: str) -> list[str]:
    probe = (f"import json, sys; {code}; "
             f"print(json.dumps(sorted(m for m in {list(HEAVY)!r} if m in sys.modules)))")
    return json.loads(subprocess.run([sys.executable, "-c", probe], capture_output=True,
                                     text=True, check=True).stdout)


def test_import_engine_loads_no_heavy_module():
    assert _loaded_after("import engine") == []


def test_engine_stats_loads_scipy_stats_only_for_a_root():
    assert _loaded_after("import engine.stats as s; s.chi2_isf(0.05, 2)") == []
    assert "scipy.stats" in _loaded_after("import engine.stats as s; s.delta0_for(0.01, 0.8)")


def test_a_submodule_import_does_not_load_the_others():
    assert _loaded_after("from engine.errors import EngineError") == []


@pytest.mark.parametrize("name", engine.__all__)
def test_every_public_name_resolves_to_its_definition(name):
    value = getattr(engine, name)
    assert getattr(value, "__name__", name) == name
    assert value.__module__.startswith("engine.")
    assert name in dir(engine)


def test_ransac_is_the_function_although_a_submodule_has_its_name():
    import importlib

    module = importlib.import_module("engine.ransac")
    assert engine.ransac is module.ransac
    from engine import ransac
    assert callable(ransac) and ransac.__module__ == "engine.ransac"


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_name"):
        engine.no_such_name  # noqa: B018

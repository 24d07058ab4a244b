"""One table of algorithms serves the package's names, the suites and the zoo runner."""

import inspect

import pytest

import sb3_modt
from sb3_modt.algorithms import ALGORITHMS, FAMILIES, entry_of
from sb3_modt.common.signatures import constructor_defaults, constructor_parameters


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_entry_loads_its_class_under_its_name(name: str) -> None:
    entry = ALGORITHMS[name]
    cls = entry.load()
    assert cls.__name__ == name and getattr(sb3_modt, name) is cls
    assert entry.family in FAMILIES and entry.policy in cls.policy_aliases


def test_suites_zoo_and_package_list_the_same_algorithms() -> None:
    from sb3_modt.benchmark.suite import algorithm_classes
    from sb3_modt.zoo.config import ALGOS

    assert set(algorithm_classes()) == set(ALGORITHMS) == set(sb3_modt.__all__) - {"__version__"}
    assert {cls.__name__ for cls in ALGOS.values()} == set(ALGORITHMS)
    zoo_names = [zoo for entry in ALGORITHMS.values() for zoo in entry.zoo_names]
    assert len(zoo_names) == len(set(zoo_names)) == len(ALGOS)


def test_unknown_names_are_refused_with_the_known_ones() -> None:
    with pytest.raises(KeyError, match=r"unknown algorithm 'MODTX'; known: \['BC'"):
        entry_of("MODTX")


def test_constructor_reading_follows_kwargs_and_lets_a_subclass_default_win() -> None:
    from sb3_modt import DT, MODT

    dt, modt = constructor_parameters(DT), constructor_parameters(MODT)
    assert set(modt) <= set(dt) and "self" not in dt  # DT passes the rest on to MODT through **kwargs
    own = inspect.signature(DT.__init__).parameters
    for name in own:
        if name in dt and own[name].default is not inspect.Parameter.empty:
            assert constructor_defaults(DT)[name] == own[name].default
    assert constructor_defaults(DT)["optimizer"] != constructor_defaults(MODT)["optimizer"]  # AdamW vs LAMB

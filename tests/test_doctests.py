"""The ``>>>`` examples of the public modules run as tests."""
import doctest
import importlib

import pytest

MODULES = ["perimeter_defense.planner", "perimeter_defense.env", "perimeter_defense.observation",
           "emfac.modules.neighbourhood", "emfac.evaluate",
           "emfac.losses.imitation", "emfac.extras", "emfac.recipes",
           "emfac.experiments.store_reading", "emfac.experiments.claims", "emfac.experiments.store_tables",
           "emfac.experiments.scaling", "emfac.experiments.prose_check",
           "emfac.experiments.walk", "emfac.modules.critic_inputs",
           "emfac.modules.attention", "emfac.modules.high_level_action", "benchmarks.peer_eval",
           "emfac.trainer", "emfac.learners.base", "emfac.learners.hatd3", "emfac.learners.emfac",
           "emfac.learners.dagger", "emfac.losses.td3", "emfac.replay",
           "emfac.modules.exploration", "emfac.modules.borrowed", "emfac.memory",
           "emfac.compiled"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0

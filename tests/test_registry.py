"""The part tables of emfac.registry: every built-in name resolves, lazily, to a factory."""
import subprocess
import sys

import pytest

from emfac import registry
from emfac.recipes import RecipeError, compose

TABLES = [registry.ACTORS, registry.CRITIC_INPUTS, registry.LOSSES, registry.LEARNERS]


@pytest.mark.parametrize("table", TABLES, ids=lambda t: t.kind)
def test_every_builtin_entry_resolves_to_a_callable(table):
    assert len(table) > 0
    for name in table:
        assert callable(table[name]), name


def test_the_tables_list_their_names_without_importing_torch():
    code = ("import sys; from emfac import registry as r; "
            "names = [n for t in (r.ACTORS, r.CRITIC_INPUTS, r.LOSSES, r.LEARNERS) for n in t]; "
            "assert 'emfac' in names and 'td3_team' in r.LOSSES and 'x' not in r.LOSSES; "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_name_is_registered_once_and_an_unknown_one_lists_the_known():
    table = registry.Registry("widget", {"a": "emfac.registry:Registry"})
    table.register("b")(len)
    assert table["b"] is len and table["a"] is registry.Registry
    with pytest.raises(KeyError, match="registered twice"):
        table.register("a")(len)
    with pytest.raises(KeyError, match="unknown widget 'c'; known: a, b"):
        table.get_or_raise("c")


def test_a_recipe_naming_an_unknown_part_is_refused_and_a_registered_one_accepted():
    with pytest.raises(RecipeError, match="unknown algo.loss 'td4'"):
        compose("itd3_5v5", ["algo.loss=td4"])
    name = "test_registry_local_copy"
    registry.CRITIC_INPUTS.register(name)(registry.CRITIC_INPUTS["local"])
    try:
        assert compose("itd3_5v5", [f"algo.critic_input={name}"]).algo.critic_input == name
    finally:
        registry.CRITIC_INPUTS._entries.pop(name)


def test_a_learner_refuses_an_option_of_another_algorithm():
    from emfac.trainer import Trainer

    tiny = ["env.num_envs=2", "trainer.batch_size=8", "trainer.progress=false"]
    with pytest.raises(RecipeError, match="algo.actor_update='sequential' is not one that the "
                                          "itd3 learner has; it has simultaneous"):
        Trainer(compose("itd3_2v2", [*tiny, "algo.actor_update=sequential"]))
    with pytest.raises(RecipeError, match="has no learner"):
        compose("itd3_2v2", ["algo.name=itd4"])
    with pytest.raises(RecipeError, match="reads EMFAC's representation modules"):
        Trainer(compose("itd3_2v2", [*tiny, "algo.critic_input=emfac"]))

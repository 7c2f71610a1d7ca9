"""Exploration noise per control variant (algo.exploration_noise_by_control)."""
import pytest
import torch
from tensordict import TensorDict
from test_trainer_common import TINY, game  # noqa: F401
from torchrl.envs.utils import ExplorationType, set_exploration_type

from emfac.errors import RecipeError
from emfac.modules.exploration import PerTypeGaussianNoise
from emfac.recipes import compose
from emfac.trainer import Trainer

ACTION, TYPE = ("defenders", "action"), ("defenders", "dynamics_type")


def _spec(n):
    from torchrl.data import Bounded, Composite

    return Composite({ACTION: Bounded(-1, 1, (n, 2))})


def test_each_agent_draws_the_noise_scale_of_its_own_type():
    sigma = torch.tensor([0.02, 0.1, 0.3])
    noise = PerTypeGaussianNoise(_spec(6), sigma, ACTION, TYPE)
    types = torch.tensor([0, 1, 2, 2, 1, 0]).expand(20000, 6)
    td = TensorDict({ACTION: torch.zeros(20000, 6, 2), TYPE: types}, [20000])
    torch.manual_seed(0)
    out = noise(td.clone())[ACTION]
    for t, s in enumerate(sigma.tolist()):  # far from the bounds: no clipping
        assert out[types == t].std().item() == pytest.approx(s, rel=0.03)
    near_bound = td.clone()
    near_bound[ACTION] += 0.99
    assert noise(near_bound)[ACTION].max() <= 1.0  # projected on the spec
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert (noise(td.clone())[ACTION] == 0).all()


def test_a_recipe_sets_the_scale_per_control_variant_and_bad_names_are_refused():
    tr = Trainer(compose("itd3_3v3", [
        *TINY, "algo.exploration_noise=0.05",
        "algo.exploration_noise_by_control={missile_sluggish: 0.2, velocity: 0.01}"]))
    sigma = tr.noise.sigma_by_type  # variant of type t: t // 4
    assert sigma.tolist() == pytest.approx([0.05] * 4 + [0.2] * 4 + [0.05] * 4 + [0.01] * 4)
    td = tr.env.reset()
    out = tr.explore(td)
    assert out[ACTION].shape == (4, 3, 2)
    with pytest.raises(RecipeError, match="unknown control variant.*missile_fast"):
        Trainer(compose("itd3_3v3", [*TINY,
                                     "algo.exploration_noise_by_control={missile_fast: 0.1}"]))
    with pytest.raises(RecipeError, match="needs the perimeter game"):
        Trainer(compose("itd3_pendulum", ["trainer.progress=false",
                                          "algo.exploration_noise_by_control={velocity: 0.1}"]))

"""GoalFrame: the tool's place about the object, seen from the goal, for the terminal value."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_airl.modules import GoalFrame, TerminalValue

GOAL = (0.6, 0.0)


def frame(**kw) -> GoalFrame:
    return GoalFrame(4, object_dims=[0, 1], tool_dims=[2, 3], goal=GOAL, **kw)


def rotate(points: torch.Tensor, angle: float, about=GOAL) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    about = torch.tensor(about)
    p = points - about
    return torch.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1) + about


def test_the_features_are_the_distance_and_the_offset_along_and_across_the_goal_direction():
    torch.manual_seed(0)
    obj, tool = torch.rand(50, 2), torch.rand(50, 2)
    out = frame()(torch.cat([obj, tool], -1))
    to_goal = torch.tensor(GOAL) - obj
    dist = to_goal.norm(dim=-1)
    e = to_goal / dist[:, None]
    d = tool - obj
    assert torch.allclose(out[:, 0], dist, atol=1e-6)
    assert torch.allclose(out[:, 1], (d * e).sum(-1), atol=1e-6)
    assert torch.allclose(out[:, 2], e[:, 0] * d[:, 1] - e[:, 1] * d[:, 0], atol=1e-6)
    # The tool's distance from the object is kept: along and across are its two components.
    assert torch.allclose(out[:, 1:].norm(dim=-1), d.norm(dim=-1), atol=1e-6)


def test_a_configuration_turned_about_the_goal_has_the_same_features():
    # What makes a far start's diagonal push the central start's straight one.
    torch.manual_seed(1)
    obj, tool = torch.rand(20, 2), torch.rand(20, 2)
    base = frame()(torch.cat([obj, tool], -1))
    for angle in (0.3, -1.1, 2.5):
        turned = frame()(torch.cat([rotate(obj, angle), rotate(tool, angle)], -1))
        assert torch.allclose(turned, base, atol=1e-5)
    # A mirror through the goal's axis changes the sign of `across` only.
    flip = torch.tensor([1.0, -1.0])
    mirrored = frame()(torch.cat([obj * flip, tool * flip], -1))
    assert torch.allclose(mirrored, base * torch.tensor([1.0, 1.0, -1.0]), atol=1e-6)


def test_normalised_observations_are_read_in_the_units_of_the_goal():
    torch.manual_seed(2)
    loc, scale = torch.randn(4), torch.rand(4) + 0.5
    raw = torch.rand(30, 4)
    assert torch.allclose(frame(loc=loc, scale=scale)((raw - loc) / scale), frame()(raw), atol=1e-5)


def test_an_object_on_the_goal_gives_finite_features_and_gradients():
    obs = torch.tensor([[0.6, 0.0, 0.55, 0.0]], requires_grad=True)
    out = frame()(obs)
    out.sum().backward()
    assert torch.isfinite(out).all() and torch.isfinite(obs.grad).all()
    assert out[0].tolist() == pytest.approx([0.0, -0.05, 0.0], abs=1e-6)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"object_dims": [0], "tool_dims": [2, 3]}, "a plane position"),
        ({"object_dims": [0, 1], "tool_dims": [2, 9]}, "tool_dims must be distinct indices"),
        ({"goal": [0.6, 0.0, 0.1]}, "goal must be a plane position"),
        ({"goal": [float("nan"), 0.0]}, "goal"),
        ({"scale": torch.zeros(4)}, "scale must be non-zero"),
        ({"loc": torch.zeros(3)}, "loc and scale must be [4]"),
    ],
)
def test_bad_arguments_are_refused_by_name(kw, message):
    args = {"object_dims": [0, 1], "tool_dims": [2, 3], "goal": GOAL, **kw}
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        GoalFrame(4, **args)


def test_a_value_reads_the_goal_frame_instead_of_observation_entries():
    value = TerminalValue(4, feature_map=frame(), hidden_size=8)
    obs = torch.rand(6, 4)
    assert torch.equal(value.features(obs), frame()(obs))
    value.update_normalizers(obs, reward=torch.randn(6))
    assert value(obs).shape == (6,)
    with pytest.raises(ValueError, match="input_dims or feature_map"):
        TerminalValue(4, input_dims=[0, 1], feature_map=frame())
    with pytest.raises(ValueError, match="out_features"):
        TerminalValue(4, feature_map=torch.nn.Identity())

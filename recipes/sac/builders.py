"""Builders of the SAC recipe: TorchRL's own SAC (actor, twin Q, SACLoss, SoftUpdate)."""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}


def make_sac_agent(cfg: DictConfig, env) -> nn.ModuleList:
    """Actor (tanh-Gaussian) and twin Q-value networks, as in TorchRL's sota SAC."""
    action_spec = env.action_spec_unbatched
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = action_spec.shape[-1]
    activation = ACTIVATIONS[cfg.network.activation]
    actor_net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=2 * act_dim,
            num_cells=list(cfg.network.hidden_sizes),
            activation_class=activation,
        ),
        NormalParamExtractor(
            scale_mapping=f"biased_softplus_{cfg.network.default_policy_scale}",
            scale_lb=cfg.network.scale_lb,
        ),
    )
    actor = ProbabilisticActor(
        module=TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        default_interaction_type=InteractionType.RANDOM,
        return_log_prob=False,
    )
    qvalue = ValueOperator(
        MLP(
            in_features=obs_dim + act_dim,
            out_features=1,
            num_cells=list(cfg.network.hidden_sizes),
            activation_class=activation,
        ),
        in_keys=["observation", "action"],
    )
    model = nn.ModuleList([actor, qvalue])
    with torch.no_grad():
        td = env.fake_tensordict()
        for net in model:
            net(td)  # initialises lazy shapes and checks keys
    return model


def make_loss_module(cfg: DictConfig, model: nn.ModuleList):
    loss = SACLoss(
        actor_network=model[0],
        qvalue_network=model[1],
        num_qvalue_nets=2,
        loss_function="l2",
        delay_actor=False,
        delay_qvalue=True,
        alpha_init=cfg.optim.alpha_init,
    )
    loss.make_value_estimator(gamma=cfg.optim.gamma)
    target = SoftUpdate(loss, eps=cfg.optim.target_update_polyak)
    return loss, target


def make_optimizers(cfg: DictConfig, loss: SACLoss):
    kwargs = {"lr": cfg.optim.lr, "weight_decay": cfg.optim.weight_decay, "eps": cfg.optim.adam_eps}
    actor = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), **kwargs)
    critic = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), **kwargs)
    alpha = torch.optim.Adam([loss.log_alpha], lr=cfg.optim.lr)
    return actor, critic, alpha


def make_replay_buffer(cfg: DictConfig) -> TensorDictReplayBuffer:
    # Uniform sampling: TorchRL's prioritized buffers need its C++ extension, which does not load
    # with torch 2.13.
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay_buffer.size),
        batch_size=cfg.replay_buffer.batch_size,
    )

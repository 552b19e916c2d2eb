"""Networks of the off-policy agents: twin critics, the squashed-Gaussian actor, and SA's
networks for its soft actor-critic (docs/off-policy-sa.md).

The actor and critics follow Stable-Baselines3's SAC: fully connected layers (256-256 ReLU by
default) with PyTorch's default initialisation, a Gaussian with a state-dependent log standard
deviation clamped to [−20, 2], squashed by tanh. The twin critics run as one batched matrix
product per layer (:class:`TwinQ`) rather than two networks.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

from seqpgm.rl.nets import MLP, SkillAttention, activation_module, layer_init
from seqpgm.rl.sac_losses import LOG_STD_MAX, LOG_STD_MIN

__all__ = ["SACNet", "SkillSACNet", "SquashedGaussianActor", "TwinQ"]


def _plain_mlp(in_dim: int, hidden: tuple[int, ...], activation: str) -> nn.Sequential:
    """Linear layers with PyTorch's default initialisation and an activation after each."""
    module = activation_module(activation)
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), module()]
        in_dim = width
    return nn.Sequential(*layers)


class TwinQ(nn.Module):
    """K critics of the same widths as one batched product per layer.

    Layer l holds ``weight_l`` (K, in, out) and ``bias_l`` (K, 1, out), initialised as K
    independent ``nn.Linear`` layers (PyTorch's default); ``forward`` computes every critic on
    the same inputs with ``baddbmm``: one kernel per layer instead of K.

    Parameters
    ----------
    in_dim : int
        Input width (e.g. obs_dim + action_dim).
    hidden : tuple of int
        Hidden widths; the output layer has width 1.
    activation : str
        Hidden activation, a key of :data:`seqpgm.rl.nets.ACTIVATIONS`.
    count : int
        K, the number of critics (2: the twin critics of clipped double Q).
    """

    def __init__(
        self, in_dim: int, hidden: tuple[int, ...], activation: str = "relu", count: int = 2
    ) -> None:
        super().__init__()
        self.count = count
        self.activation = activation_module(activation)()
        widths = [in_dim, *hidden, 1]
        self.num_layers = len(widths) - 1
        for index, (n_in, n_out) in enumerate(itertools.pairwise(widths)):
            layers = [nn.Linear(n_in, n_out) for _ in range(count)]
            weight = torch.stack([layer.weight.detach().T for layer in layers])
            bias = torch.stack([layer.bias.detach()[None] for layer in layers])
            self.register_parameter(f"weight_{index}", nn.Parameter(weight.contiguous()))
            self.register_parameter(f"bias_{index}", nn.Parameter(bias))

    def forward(self, inputs: torch.Tensor, detach_parameters: bool = False) -> torch.Tensor:
        """Every critic at ``inputs``.

        Parameters
        ----------
        inputs : Tensor, shape (B, in_dim)
        detach_parameters : bool
            Use the weights as constants: the result still differentiates in ``inputs`` (an
            actor's loss through the critics) but gives the weights no gradient, and autograd
            computes none.

        Returns
        -------
        Tensor, shape (K, B)
        """
        x = inputs.expand(self.count, *inputs.shape)
        for index in range(self.num_layers):
            weight = getattr(self, f"weight_{index}")
            bias = getattr(self, f"bias_{index}")
            if detach_parameters:
                weight, bias = weight.detach(), bias.detach()
            x = torch.baddbmm(bias, x, weight)
            if index < self.num_layers - 1:
                x = self.activation(x)
        return x.squeeze(-1)


class SquashedGaussianActor(nn.Module):
    """π(a | x): an MLP, then a mean and a log standard deviation (clamped to [−20, 2]) of the
    Gaussian that :func:`~seqpgm.rl.sac_losses.squashed_gaussian` squashes by tanh."""

    def __init__(
        self, in_dim: int, action_dim: int, hidden: tuple[int, ...], activation: str = "relu"
    ) -> None:
        super().__init__()
        self.body = _plain_mlp(in_dim, hidden, activation)
        width = hidden[-1] if hidden else in_dim
        self.mean = nn.Linear(width, action_dim)
        self.log_std = nn.Linear(width, action_dim)

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and clamped log-std, each (..., action_dim), for inputs (..., in_dim)."""
        hidden = self.body(inputs)
        return self.mean(hidden), self.log_std(hidden).clamp(LOG_STD_MIN, LOG_STD_MAX)


class SACNet(nn.Module):
    """Flat SAC's trained parameters: the actor π(a | s), twin critics Q_i(s, a) and log α.

    (The target critics are a copy kept by the agent, outside this module.)
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: tuple[int, ...] = (256, 256),
        activation: str = "relu",
        init_alpha: float = 1.0,
    ) -> None:
        super().__init__()
        self.actor = SquashedGaussianActor(obs_dim, action_dim, hidden, activation)
        self.critic = TwinQ(obs_dim + action_dim, hidden, activation)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(init_alpha)))


class SkillSACNet(nn.Module):
    """Skill-Action's networks for the soft actor-critic (docs/off-policy-sa.md).

    * ``contexts`` (M + 1, E): rows 0 … M − 1 are W_S (ô = W_Sᵀ o), row M the learned start
      context, ô_{t−1} at an episode's first step (as :class:`~seqpgm.rl.nets.SkillActionNet`).
    * Skill policy π_O(o_t | s_t, ô_{t−1}), the thesis form of eq. 2.35-2.37 (the layers and
      initialisation of :class:`~seqpgm.rl.nets.SkillActionNet`): ``Linear(concat[s_t,
      ô_{t−1}])`` → attention over W_S (:class:`~seqpgm.rl.nets.SkillAttention`) → LayerNorm →
      FFN → Linear(M) logits.
    * Action decoder π_A(a_t | s_t, ô_t): a :class:`SquashedGaussianActor` on concat[s_t, ô_t]
      (eq. 2.38, with SAC's tanh-squashed Gaussian in place of eq. 2.39's).
    * Twin soft critics Q_i(s_t, ô_t, a_t) on concat[s_t, ô_t, a_t] (:class:`TwinQ`): the
      soft Q_A of eq. 2.30, which is all the augmented MDP needs (eq. S.3).
    * ``log_alpha`` (2,): log α_A (actions) and log α_O (skills).
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        num_skills: int = 4,
        embed_dim: int = 40,
        num_heads: int = 1,
        hidden: tuple[int, ...] = (256, 256),
        activation: str = "relu",
        init_alpha: float = 1.0,
    ) -> None:
        super().__init__()
        self.num_skills = num_skills
        module = activation_module(activation)
        contexts = torch.randn(num_skills + 1, embed_dim) / math.sqrt(embed_dim)
        contexts[num_skills] = 0.0
        self.contexts = nn.Parameter(contexts)
        self.query = layer_init(nn.Linear(obs_dim + embed_dim, embed_dim))
        self.attention = SkillAttention(embed_dim, num_heads)
        self.norm = nn.LayerNorm(embed_dim)
        self.skill_body = MLP(embed_dim, hidden, module)
        self.skill_logits = layer_init(nn.Linear(self.skill_body.out_dim, num_skills), 1e-3)
        self.decoder = SquashedGaussianActor(obs_dim + embed_dim, action_dim, hidden, activation)
        self.critic = TwinQ(obs_dim + embed_dim + action_dim, hidden, activation)
        self.log_alpha = nn.Parameter(torch.full((2,), math.log(init_alpha)))

    @property
    def skills(self) -> torch.Tensor:
        """W_S, shape (M, E) (a view of ``contexts``)."""
        return self.contexts[: self.num_skills]

    def skill_logits_of(self, obs: torch.Tensor, prev_skill: torch.Tensor) -> torch.Tensor:
        """Logits of π_O(o_t | s_t, ô_{t−1}), shape (B, M); ``prev_skill`` (B,) in 0 … M."""
        query = self.query(torch.cat([obs, self.contexts[prev_skill]], -1))  # eq. 2.35
        density = self.norm(self.attention(query, self.skills))  # eq. 2.36
        return self.skill_logits(self.skill_body(density))  # eq. 2.37

    def decoder_all(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of π_A(· | s, ô_o) for every skill o, each (B, M, A)."""
        return self.decoder(self.with_every_skill(obs, self.skills))

    def with_every_skill(self, obs: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """concat[s, ô_o] for every row of ``skills`` (M, E): shape (B, M, D + E)."""
        batch, m = obs.shape[0], skills.shape[0]
        return torch.cat([obs[:, None].expand(batch, m, -1), skills[None].expand(batch, m, -1)], -1)

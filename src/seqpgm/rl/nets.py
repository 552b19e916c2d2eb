"""Networks of the on-policy agents: MLPs, Gaussian heads, and the Skill-Action networks.

Equations are numbered as in the thesis (§2.3.3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

__all__ = [
    "ACTIVATIONS",
    "MLP",
    "ActorCritic",
    "GaussianHead",
    "SkillActionNet",
    "SkillAttention",
    "actor_sampler",
    "layer_init",
    "skill_action_sampler",
]


ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
"""Hidden-layer activations by their config name."""

# the same activations for the numpy acting paths (ReLU as max(0, x), without a wrapper)
_NUMPY_ACTIVATIONS: dict[str, Callable[[NDArray[np.float32]], NDArray[np.float32]]] = {
    "tanh": np.tanh,
    "relu": partial(np.maximum, 0.0),
}


def activation_module(name: str) -> type[nn.Module]:
    """The module class of an activation name (a key of :data:`ACTIVATIONS`)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


def layer_init(layer: nn.Linear, scale: float = 1.0) -> nn.Linear:
    """Orthogonal weights with gain ``scale`` and zero bias (the DAC / DeepRL initialisation)."""
    nn.init.orthogonal_(layer.weight, gain=scale)
    nn.init.zeros_(layer.bias)
    return layer


class MLP(nn.Sequential):
    """Fully connected layers with an activation after each, e.g. 64-64 tanh."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], activation: type[nn.Module]) -> None:
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [layer_init(nn.Linear(in_dim, width)), activation()]
            in_dim = width
        super().__init__(*layers)
        self.out_dim = in_dim


class GaussianHead(nn.Module):
    """Diagonal Gaussian: mean ``tanh(Linear(h))``, state-independent std ``softplus(p)``.

    DAC's PPO parameterisation; the std starts at softplus(0) ≈ 0.69.
    """

    def __init__(self, in_dim: int, action_dim: int, state_dependent_std: bool = False) -> None:
        super().__init__()
        self.mean = layer_init(nn.Linear(in_dim, action_dim), 1e-3)
        self.std_param = nn.Parameter(torch.zeros(action_dim))
        # the SA author's code's variant: std = softplus(Linear(h))
        self.std_layer = (
            layer_init(nn.Linear(in_dim, action_dim), 1e-3) if state_dependent_std else None
        )

    def forward(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = torch.tanh(self.mean(hidden))
        if self.std_layer is not None:
            return mean, F.softplus(self.std_layer(hidden) + self.std_param)
        return mean, F.softplus(self.std_param).expand_as(mean)


def gaussian_log_prob(action: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Log density of a diagonal Gaussian, summed over action dimensions; shape (B,)."""
    var = std * std
    return (-((action - mean) ** 2) / (2 * var) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(std: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian, summed over action dimensions; shape (B,)."""
    return (0.5 + 0.5 * math.log(2 * math.pi) + std.log()).sum(-1)


class ActorCritic(nn.Module):
    """PPO's separate actor and critic, 64-64 tanh each (the DAC settings; ``activation``
    names another hidden-layer activation, e.g. ``"relu"`` as DAC ran dm_control)."""

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "tanh",
    ) -> None:
        super().__init__()
        self.activation = activation
        module = activation_module(activation)
        self.actor_body = MLP(obs_dim, hidden, module)
        self.actor_head = GaussianHead(self.actor_body.out_dim, action_dim)
        self.critic_body = MLP(obs_dim, hidden, module)
        self.critic_head = layer_init(nn.Linear(self.critic_body.out_dim, 1), 1e-3)

    def policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of π(a | s), each (B, action_dim)."""
        return self.actor_head(self.actor_body(obs))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (B,)."""
        return self.critic_head(self.critic_body(obs)).squeeze(-1)


class SkillAttention(nn.Module):
    """Multi-head attention of one query over the skill context matrix (eq. 2.33-2.34).

    ``MHA(q, W_S, W_S) = Concat[head_1 … head_h] W^H`` with
    ``head_i = softmax((q W_i^q)(W_S W_i^K)ᵀ / √d) (W_S W_i^V)``. The key and value projections
    share one Linear (the same maps, fused), and the products are plain matrix multiplications:
    with a query of length one, ``nn.MultiheadAttention``'s bookkeeping (or einsum) would cost
    more than the arithmetic at every environment step.
    """

    def __init__(self, embed_dim: int, num_heads: int = 1) -> None:
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError("embed_dim must be divisible by num_heads")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        self.scale = 1.0 / math.sqrt(self.head_dim)
        self.query = nn.Linear(embed_dim, embed_dim)
        self.key_value = nn.Linear(embed_dim, 2 * embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)

    def forward(self, query: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """query (B, E), skills (M, E) → attended output (B, E)."""
        q = self.query(query)
        k, v = self.key_value(skills).split(self.embed_dim, dim=-1)
        if self.num_heads == 1:
            return self.out(((q @ k.T) * self.scale).softmax(-1) @ v)
        batch, m, h, d = q.shape[0], k.shape[0], self.num_heads, self.head_dim
        qh = q.view(batch, h, d).transpose(0, 1)  # (h, B, d)
        kh = k.view(m, h, d).permute(1, 2, 0)  # (h, d, M)
        vh = v.view(m, h, d).transpose(0, 1)  # (h, M, d)
        attended = ((qh @ kh) * self.scale).softmax(-1) @ vh  # (h, B, d)
        return self.out(attended.transpose(0, 1).reshape(batch, self.embed_dim))


class SkillActionNet(nn.Module):
    """The Skill-Action networks of thesis §2.3.3 and §3.5.

    * ``skills`` W_S (M × E): row o is the skill context vector ô = W_Sᵀ o.
    * ``start`` (E,): a learned context used as ô_{t−1} at an episode's first step (index M).
    * Skill policy P(o_t | s_t, ô_{t−1}) (eq. 2.35-2.37): ``Linear(concat[s_t, ô_{t−1}])`` → MHA
      over W_S → LayerNorm → FFN E-64-64 ReLU → Linear(M) logits.
    * Action decoder P(a_t | s_t, ô_t) (eq. 2.38-2.39): FFN(concat[s_t, ô_t]) 64-64 ReLU →
      Gaussian with tanh mean and state-independent softplus std.
    * One critic Q_O[s_t, ô_t] (eq. 2.40): FFN 64-64 ReLU → 1. With ``wide_critic`` it is the
      wide skill-action value Q_O[s_t, ô_t, ô_{t−1}] of §3.4.2 (input concat[s_t, ô_t, ô_{t−1}],
      ô_{t−1} the start context at an episode's first step), and the skill value upon arrival
      V[s_t, ô_{t−1}] = Σ_o P(o | s_t, ô_{t−1}) Q_O[s_t, o, ô_{t−1}] is wide through both factors.

    ``activation`` replaces the ReLU of these FFNs (and of the two-token first-step FFN), e.g.
    ``"tanh"``; the two-token state token keeps its ReLU.

    Options reproduce the author's code: ``query="two_token"`` (the tokens
    LayerNorm(ReLU(Linear(s_t))) and the detached ô_{t−1} attend over W_S separately, their
    outputs concatenated → Linear(2E → M); at an episode's first step a separate FFN
    s → 64 → M gives the logits) and ``state_dependent_std``.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        num_skills: int = 4,
        embed_dim: int = 40,
        num_heads: int = 1,
        hidden: tuple[int, ...] = (64, 64),
        query: str = "thesis",
        state_dependent_std: bool = False,
        activation: str = "relu",
        wide_critic: bool = False,
    ) -> None:
        super().__init__()
        if query not in ("thesis", "two_token"):
            raise ValueError(f"query must be 'thesis' or 'two_token', got {query!r}")
        self.query_mode = query
        self.activation = activation
        module = activation_module(activation)
        self.num_skills = num_skills
        # Rows 0 … M−1 are W_S, row M the episode-start context: one tensor, so that looking up
        # ô_{t−1} needs no concatenation at every step.
        contexts = torch.randn(num_skills + 1, embed_dim) / math.sqrt(embed_dim)
        contexts[num_skills] = 0.0
        self.contexts = nn.Parameter(contexts)
        self.query = layer_init(nn.Linear(obs_dim + embed_dim, embed_dim))
        self.attention = SkillAttention(embed_dim, num_heads)
        self.norm = nn.LayerNorm(embed_dim)
        self.skill_body = MLP(embed_dim, hidden, module)
        self.skill_logits = layer_init(nn.Linear(self.skill_body.out_dim, num_skills), 1e-3)
        self.action_body = MLP(obs_dim + embed_dim, hidden, module)
        self.action_head = GaussianHead(self.action_body.out_dim, action_dim, state_dependent_std)
        self.wide_critic = wide_critic
        critic_in = obs_dim + (2 if wide_critic else 1) * embed_dim
        self.critic_body = MLP(critic_in, hidden, module)
        if query == "two_token":
            self.state_token = nn.Sequential(
                layer_init(nn.Linear(obs_dim, embed_dim)), nn.ReLU(), nn.LayerNorm(embed_dim)
            )
            self.two_token_logits = layer_init(nn.Linear(2 * embed_dim, num_skills), 1e-3)
            self.first_step = nn.Sequential(
                MLP(obs_dim, (hidden[0],), module),
                layer_init(nn.Linear(hidden[0], num_skills), 1e-3),
            )
        self.critic_head = layer_init(nn.Linear(self.critic_body.out_dim, 1), 1e-3)

    @property
    def is_thesis_form(self) -> bool:
        """The thesis' form: eq. 2.35's query, one attention head, a state-independent std
        (the fast acting step and the hand-written update gradient cover this form only)."""
        return (
            self.query_mode == "thesis"
            and self.attention.num_heads == 1
            and self.action_head.std_layer is None
        )

    @property
    def skills(self) -> torch.Tensor:
        """W_S, shape (M, E) (a view of the parameter ``contexts``)."""
        return self.contexts[: self.num_skills]

    def skill_logits_of(self, obs: torch.Tensor, prev_skill: torch.Tensor) -> torch.Tensor:
        """Logits of P(o_t | s_t, ô_{t−1}), shape (B, M); ``prev_skill`` in 0 … M (M = start)."""
        if self.query_mode == "two_token":
            return self._two_token_logits(obs, prev_skill)
        prev_context = self.contexts[prev_skill]
        query = self.query(torch.cat([obs, prev_context], dim=-1))  # eq. 2.35
        density = self.norm(self.attention(query, self.skills))  # eq. 2.36
        return self.skill_logits(self.skill_body(density))

    def _two_token_logits(self, obs: torch.Tensor, prev_skill: torch.Tensor) -> torch.Tensor:
        state_out = self.attention(self.state_token(obs), self.skills)
        skill_out = self.attention(self.contexts[prev_skill].detach(), self.skills)
        logits = self.two_token_logits(torch.cat([state_out, skill_out], -1))
        starting = (prev_skill == self.num_skills)[:, None]
        return torch.where(starting, self.first_step(obs), logits)

    def action_of(
        self, obs: torch.Tensor, skill: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of P(a_t | s_t, ô_t) for skill indices (B,)."""
        return self.action_head(self.action_body(torch.cat([obs, self.contexts[skill]], dim=-1)))

    def action_and_q(
        self, obs: torch.Tensor, skill: torch.Tensor, prev_skill: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean and std of P(a_t | s_t, ô_t) and Q_O (B,), sharing the input; ``prev_skill``
        (0 … M) is required by the wide critic and ignored otherwise."""
        inputs = torch.cat([obs, self.contexts[skill]], dim=-1)
        mean, std = self.action_head(self.action_body(inputs))
        return mean, std, self._critic(inputs, prev_skill)

    def q_of(
        self, obs: torch.Tensor, skill: torch.Tensor, prev_skill: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Q_O[s_t, ô_t] (wide: Q_O[s_t, ô_t, ô_{t−1}]) for skill indices (B,), shape (B,)."""
        return self._critic(torch.cat([obs, self.contexts[skill]], -1), prev_skill)

    def q_all(self, obs: torch.Tensor, prev_skill: torch.Tensor | None = None) -> torch.Tensor:
        """Q_O[s_t, ô] for every skill ô (wide: Q_O[s_t, ô, ô_{t−1}]), shape (B, M)."""
        batch, m = obs.shape[0], self.num_skills
        parts = [obs[:, None, :].expand(batch, m, -1), self.skills[None].expand(batch, m, -1)]
        if self.wide_critic:
            previous = self.contexts[self._previous(prev_skill)]
            parts.append(previous[:, None, :].expand(batch, m, -1))
        return self.critic_head(self.critic_body(torch.cat(parts, -1))).squeeze(-1)

    def arrival_value(self, obs: torch.Tensor, prev_skill: torch.Tensor) -> torch.Tensor:
        """V[s_t, ô_{t−1}] = Σ_o P(o | s_t, ô_{t−1}) Q_O[s_t, o] (eq. 2.28; wide: the sum over
        Q_O[s_t, o, ô_{t−1}]), shape (B,)."""
        probs = self.skill_logits_of(obs, prev_skill).softmax(-1)
        return (probs * self.q_all(obs, prev_skill)).sum(-1)

    def _previous(self, prev_skill: torch.Tensor | None) -> torch.Tensor:
        if prev_skill is None:
            raise ValueError("the wide critic Q_O[s, ô_t, ô_{t-1}] needs the previous skills")
        return prev_skill

    def _critic(self, inputs: torch.Tensor, prev_skill: torch.Tensor | None) -> torch.Tensor:
        """The critic on concat[s_t, ô_t] (and ô_{t−1} when wide), shape (B,)."""
        if self.wide_critic:
            inputs = torch.cat([inputs, self.contexts[self._previous(prev_skill)]], -1)
        return self.critic_head(self.critic_body(inputs)).squeeze(-1)


# sample(obs (B, D), previous skill (B,), Gumbel noise (B, M), normal noise (B, A)) →
# (skill (B,), action (B, A)), all numpy
SkillSampler = Callable[
    [NDArray[np.float32], NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]],
    tuple[NDArray[np.int64], NDArray[np.float32]],
]


def _layers(body: MLP) -> list[tuple[torch.Tensor, torch.Tensor]]:
    return [(m.weight, m.bias) for m in body if isinstance(m, nn.Linear)]


def _numpy_layers(
    layers: list[tuple[torch.Tensor, torch.Tensor]],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """(Wᵀ, b) of each layer as float32 numpy copies (as the modules), for ``x @ Wᵀ + b``."""
    with torch.no_grad():
        return [
            (w.detach().float().T.numpy().copy(), b.detach().float().numpy().copy())
            for w, b in layers
        ]


def actor_sampler(
    net: ActorCritic,
) -> Callable[[NDArray[np.float32], NDArray[np.float32]], NDArray[np.float32]]:
    """PPO's acting step, ``sample(obs, noise) -> mean + std·noise``, in numpy.

    The same function as ``net.policy`` (with the net's hidden activation), valid while the
    parameters are unchanged; at one
    environment step at a time, numpy's per-operation cost is a fraction of torch's. The
    update recomputes every log-probability with the module path.
    """
    body = _numpy_layers(_layers(net.actor_body))
    ((mean_wt, mean_b),) = _numpy_layers([(net.actor_head.mean.weight, net.actor_head.mean.bias)])
    with torch.no_grad():
        std = F.softplus(net.actor_head.std_param).float().numpy().copy()
    act = _NUMPY_ACTIVATIONS[net.activation]

    def sample(obs: NDArray[np.float32], noise: NDArray[np.float32]) -> NDArray[np.float32]:
        x = obs
        for weight_t, bias in body:
            x = act(x @ weight_t + bias)
        return np.tanh(x @ mean_wt + mean_b) + std * noise

    return sample


def skill_action_sampler(
    net: SkillActionNet,
) -> SkillSampler:
    """A fast acting step of :class:`SkillActionNet`, valid while its parameters are unchanged.

    The same function as ``skill_logits_of`` then ``action_of``, rearranged for one environment
    step at a time, where the framework's per-op overhead would cost more than the arithmetic:

    * the chain query → attention query → keys (eq. 2.35-2.34) has no nonlinearity, so the
      attention scores are ``s_t·P + T[o_{t−1}]`` with P and the table T over the M + 1
      previous-skill contexts computed once per rollout;
    * the value projection is folded into the output projection, LayerNorm's centring into
      the same product and its affine map into the first skill layer; the decoder's first
      layer splits into ``s_t·W_sᵀ`` and a table over the M skill contexts;
    * everything runs as numpy operations on float32 copies of the weights (folded in
      float64), taken when the sampler is made, with the net's hidden activation.

    Results agree with the module path up to float32 rounding; the update recomputes every
    log-probability with the module path.

    Returns ``sample(obs, prev_skill, gumbel, noise) -> (skill, action)``: the skill is
    ``argmax(logits + gumbel)`` (Gumbel noise (B, M): a draw from the skill policy), the action
    ``mean + std·noise``.
    """
    if not net.is_thesis_form:
        return _module_sampler(net)
    att = net.attention
    embed, obs_dim = att.embed_dim, net.query.in_features - att.embed_dim
    with torch.no_grad():
        contexts = net.contexts.double()
        skills = contexts[: net.num_skills]
        keys, values = F.linear(
            skills, att.key_value.weight.double(), att.key_value.bias.double()
        ).split(embed, -1)
        # scores = ((x W_qᵀ + b_q) W_aᵀ + b_a) Kᵀ·scale with x = [s, ô_{t−1}]
        to_scores = att.query.weight.double().T @ keys.T * att.scale  # (E, M)
        query_w = net.query.weight.double()
        score_obs = query_w[:, :obs_dim].T @ to_scores  # (D, M)
        score_table = (
            contexts @ query_w[:, obs_dim:].T + net.query.bias.double()
        ) @ to_scores + att.query.bias.double() @ to_scores  # (M + 1, M)
        # LayerNorm's centring is linear: fold it into softmax(·) V W_oᵀ + b_o
        centring = torch.eye(embed, dtype=torch.float64) - 1.0 / embed
        centred_out = values @ att.out.weight.double().T @ centring
        centred_bias = att.out.bias.double() @ centring
        # ... and its affine map into the first skill layer: (n∘g + β) W_1ᵀ + b_1
        (first_skill_w, first_skill_b), *other_skill = _layers(net.skill_body)
        # (·) √E: the variance below is then Σ(x − x̄)² + E·eps, without the division by E
        skill_w = net.norm.weight.double()[:, None] * first_skill_w.double().T * math.sqrt(embed)
        skill_b = net.norm.bias.double() @ first_skill_w.double().T + first_skill_b
        (first_w, first_b), *other_action = _layers(net.action_body)
        first_obs = first_w.double()[:, :obs_dim].T  # (D, H)
        first_table = skills @ first_w.double()[:, obs_dim:].T + first_b
        # one product with s_t serves both the scores and the decoder's first layer
        obs_product = torch.cat([score_obs, first_obs], 1)  # (D, M + H)
        std = F.softplus(net.action_head.std_param)
        (
            obs_w,
            score_tab,
            out_w,
            out_b,
            skill_w,
            skill_b,
            logits_w,
            logits_b,
            first_tab,
            mean_w,
            mean_b,
            std_n,
        ) = (
            v.detach().float().numpy().copy()
            for v in (
                obs_product,
                score_table,
                centred_out,
                centred_bias,
                skill_w,
                skill_b,
                net.skill_logits.weight.T,
                net.skill_logits.bias,
                first_table,
                net.action_head.mean.weight.T,
                net.action_head.mean.bias,
                std,
            )
        )
    skill_layers = _numpy_layers(other_skill)
    action_layers = _numpy_layers(other_action)
    m, embed_eps = net.num_skills, embed * net.norm.eps
    row_max, row_sum = np.maximum.reduce, np.add.reduce  # without ndarray.max's wrapper
    act, exp, tanh = _NUMPY_ACTIVATIONS[net.activation], np.exp, np.tanh

    def sample(
        obs: NDArray[np.float32],
        prev: NDArray[np.int64],
        gumbel: NDArray[np.float32],
        noise: NDArray[np.float32],
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        product = obs @ obs_w
        scores = product[:, :m] + score_tab[prev]  # eq. 2.34-2.35
        weights = exp(scores - row_max(scores, axis=-1, keepdims=True))
        weights /= row_sum(weights, axis=-1, keepdims=True)
        centred = weights @ out_w + out_b
        inv_std = (row_sum(centred * centred, axis=-1, keepdims=True) + embed_eps) ** -0.5
        x = act((centred @ skill_w) * inv_std + skill_b)  # eq. 2.36
        for weight_t, bias in skill_layers:
            x = act(x @ weight_t + bias)
        skill = np.argmax(x @ logits_w + (logits_b + gumbel), -1)  # eq. 2.37
        x = act(product[:, m:] + first_tab[skill])
        for weight_t, bias in action_layers:
            x = act(x @ weight_t + bias)
        return skill, tanh(x @ mean_w + mean_b) + std_n * noise  # eq. 2.38-2.39

    return sample


def _module_sampler(
    net: SkillActionNet,
) -> SkillSampler:
    """The general (multi-head) sampler through the modules."""

    def sample(
        obs: NDArray[np.float32],
        prev: NDArray[np.int64],
        gumbel: NDArray[np.float32],
        noise: NDArray[np.float32],
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        with torch.no_grad():
            obs_t, prev_t = torch.from_numpy(obs), torch.from_numpy(prev)
            skill = (net.skill_logits_of(obs_t, prev_t) + torch.from_numpy(gumbel)).argmax(-1)
            mean, std = net.action_of(obs_t, skill)
            return skill.numpy(), (mean + std * torch.from_numpy(noise)).numpy()

    return sample
